"""Wires the live view into the service: the /viser relay router and a start-up / shutdown hook.

One viser server per service process (``Settings.live``): started at start-up on ``Settings.viser_port`` (viser
rolls a busy port over to the next free one; the bound port is read back with ``get_port()``), stopped at
shutdown. The frame receiver's UDP address is published as ``SOFTMPC_LIVE_ADDRESS`` in the service's
environment, so workers spawned afterwards inherit it (``app.live.publisher.publisher_from_env``), and as
``app.state.live.receiver_address``.
"""

from __future__ import annotations

import asyncio
import logging
import os

from fastapi import FastAPI

from app.live.publisher import ENV_ADDRESS
from app.live.relay import router
from app.live.view import LiveView, default_catalog

log = logging.getLogger(__name__)


def register(app: FastAPI) -> None:
    """Add the relay routes and the live view's start-up / shutdown hooks to ``app``."""
    app.include_router(router)
    app.state.live = None
    if app.state.settings.live:
        if not hasattr(app.state, "readiness_checks"):
            app.state.readiness_checks = {}

        def live_ready() -> str:
            view: LiveView | None = app.state.live
            return "ok" if view is not None and view.healthy() else "not running"

        app.state.readiness_checks["live"] = live_ready

    async def start_live(app: FastAPI) -> None:
        settings = app.state.settings
        if not settings.live:
            return
        view = LiveView(
            host="127.0.0.1",
            port=settings.viser_port,
            catalog=default_catalog(settings),
            api_base=f"http://127.0.0.1:{settings.port}" if settings.port else None,
            api_token=settings.api_token,
        )
        await asyncio.to_thread(view.start)
        app.state.live = view
        os.environ[ENV_ADDRESS] = view.receiver_address
        log.info("live view: viser on 127.0.0.1:%d, frames on udp %s", view.port, view.receiver_address)

    async def stop_live(app: FastAPI) -> None:
        view: LiveView | None = app.state.live
        if view is None:
            return
        app.state.live = None
        if os.environ.get(ENV_ADDRESS) == view.receiver_address:
            del os.environ[ENV_ADDRESS]
        await asyncio.to_thread(view.stop)
        client = getattr(app.state, "live_http", None)
        if client is not None:
            await client.aclose()
            app.state.live_http = None

    # First to start (so workers the supervisor spawns at start-up already inherit SOFTMPC_LIVE_ADDRESS), last to
    # stop (shutdown hooks run in reverse: the workers are stopped before the view).
    app.state.startup_hooks.insert(0, start_live)
    app.state.shutdown_hooks.insert(0, stop_live)
