"""Builds the FastAPI application: REST API under /api/v1, health probes, dashboard, live-view relay."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from app.api import register as register_api
from app.api.routes import health, safety, scale
from app.live.service import register as register_live
from app.settings import Settings, get_settings
from app.web import register as register_web
from core.version import __version__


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
    app.state.startup_hooks = []
    app.state.shutdown_hooks = []
    app.include_router(health.router)
    register_api(app)  # records, jobs and the REST API under /api/v1 (app/api, app/db, app/jobs)
    register_web(app)  # the dashboard's pages and static files (app/web)
    register_live(app)  # the live 3D view: viser server, /viser relay (app/live)
    app.include_router(safety.router)  # POST /api/v1/estop (app/api/routes/safety.py, core/hardware)
    app.include_router(scale.router)  # /api/v1/sweeps, /api/v1/experiment-batches (app/api/routes/scale.py)
    return app
