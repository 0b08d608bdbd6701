"""Builds the FastAPI application: REST API under /api/v1, health probes, dashboard, live-view relay."""

from __future__ import annotations

import logging
import re
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from app.api import register as register_api
from app.live.service import register as register_live
from app.settings import Settings, get_settings
from app.web import register as register_web
from app.web.auth import RequestGuard
from core.version import __version__

_TOKEN_IN_QUERY = re.compile(r"(?i)([?&](?:token|access_token)=)[^&\s\"]*")


def redact(text: str) -> str:
    """``text`` with every ``?token=`` / ``&token=`` value replaced by ``[redacted]``."""
    return _TOKEN_IN_QUERY.sub(r"\1[redacted]", text)


class RedactTokens(logging.Filter):
    """Keeps ``?token=`` values out of the access log (uvicorn logs each request's path with its query)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
        elif isinstance(record.msg, str):
            record.msg = redact(record.msg)
        return True


def install_log_redaction() -> None:
    """Add :class:`RedactTokens` to uvicorn's access logger (once)."""
    access = logging.getLogger("uvicorn.access")
    if not any(isinstance(f, RedactTokens) for f in access.filters):
        access.addFilter(RedactTokens())


def create_app(settings: Settings | None = None) -> FastAPI:
    """The application for ``settings`` (default: from the environment)."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # Start-up hooks registered by the service parts (database, supervisor, live view) run in order;
        # shutdown runs them in reverse.
        for hook in app.state.startup_hooks:
            await hook(app)
        try:
            yield
        finally:
            for hook in reversed(app.state.shutdown_hooks):
                await hook(app)

    app = FastAPI(
        title="softmpc",
        version=__version__,
        description="Model-based control of soft robots with hybrid first-principles and learned models.",
        lifespan=lifespan,
    )
    app.state.settings = settings
    for warning in settings.warnings:
        logging.getLogger("softmpc").warning("settings: %s", warning)
    app.state.startup_hooks = []
    app.state.shutdown_hooks = []
    register_api(app)  # every REST router, records, jobs (app/api, app/db, app/jobs)
    register_web(app)  # the dashboard's pages and static files (app/web)
    register_live(app)  # the live 3D view: viser server, /viser relay (app/live)
    # Outermost: Host (DNS rebinding), Origin (cross-site) and no-token content-type checks (app/web/auth.py).
    app.add_middleware(RequestGuard, settings=settings)
    install_log_redaction()
    return app
