"""Wires the live view into the service: the /viser relay router and a start-up / shutdown hook.

One viser server per service process (``Settings.live``): started at start-up on ``Settings.viser_port`` (viser
rolls a busy port over to the next free one; the bound port is read back with ``get_port()``), stopped at
shutdown. The frame receiver's UDP address is published as ``SOFTMPC_LIVE_ADDRESS`` in the service's
environment, so workers spawned afterwards inherit it (``app.live.publisher.publisher_from_env``), and as
``app.state.live.receiver_address``.

Security: each start draws a random secret (``app.state.live_secret``). The viser server answers only requests
that carry it in the :data:`RELAY_HEADER` header, which only the service's authenticated ``/viser`` relay adds
(a page or process on this machine that opens viser's port directly gets 403, so its buttons, which call the
API with the service's token, are out of reach); and it is published as ``SOFTMPC_LIVE_SECRET`` for the
workers, whose live frames are signed with it (HMAC-SHA256) and checked by the receiver.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import http
import logging
import os
import secrets
import threading
from collections.abc import Iterator
from typing import Any

from fastapi import FastAPI

from app.live.publisher import ENV_ADDRESS, ENV_SECRET
from app.live.relay import RELAY_HEADER, router
from app.live.view import LiveView, default_catalog

_serve_lock = threading.Lock()


@contextlib.contextmanager
def relay_only(secret: str) -> Iterator[None]:
    """While viser starts its server inside this block, make that server refuse (403) every HTTP request and
    WebSocket handshake that does not carry ``secret`` in :data:`RELAY_HEADER` (checked in constant time).

    viser has no hook for this; it calls ``websockets.asyncio.server.serve(..., process_request=...)`` once, as
    it starts (``ViserServer()`` returns once the port is bound), so the guard wraps that function for the
    duration of the start only.
    """
    import websockets.asyncio.server as ws_server

    original = ws_server.serve

    def guarded(handler: Any, *args: Any, process_request: Any = None, **kwargs: Any) -> Any:
        def check(connection: Any, request: Any) -> Any:
            presented = request.headers.get(RELAY_HEADER, "")
            if not hmac.compare_digest(presented.encode(), secret.encode()):
                return connection.respond(
                    http.HTTPStatus.FORBIDDEN, "live view: open it through the service's /viser/ relay\n"
                )
            return process_request(connection, request) if process_request is not None else None

        return original(handler, *args, process_request=check, **kwargs)

    with _serve_lock:
        ws_server.serve = guarded  # type: ignore[misc,assignment]
        try:
            yield
        finally:
            ws_server.serve = original  # type: ignore[misc]


log = logging.getLogger(__name__)


def register(app: FastAPI) -> None:
    """Add the relay routes and the live view's start-up / shutdown hooks to ``app``."""
    app.include_router(router)
    app.state.live = None
    app.state.foxglove = None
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
        secret = secrets.token_hex(32)
        os.environ[ENV_SECRET] = secret  # before the view's receiver is made: it takes the secret from here
        app.state.live_secret = secret
        view = LiveView(
            host="127.0.0.1",
            port=settings.viser_port,
            catalog=default_catalog(settings),
            api_base=f"http://127.0.0.1:{settings.port}" if settings.port else None,
            api_token=settings.api_token,
        )

        def start() -> None:
            with relay_only(secret):
                view.start()

        await asyncio.to_thread(start)
        app.state.live = view
        os.environ[ENV_ADDRESS] = view.receiver_address
        log.info("live view: viser on 127.0.0.1:%d, frames on udp %s", view.port, view.receiver_address)
        if settings.foxglove_port is not None and view.receiver is not None:
            from app.live.foxglove_ws import FoxgloveLive

            bridge = FoxgloveLive(view.receiver, settings.foxglove_host, settings.foxglove_port)
            app.state.foxglove = await asyncio.to_thread(bridge.start)

    async def stop_live(app: FastAPI) -> None:
        bridge = getattr(app.state, "foxglove", None)
        if bridge is not None:
            app.state.foxglove = None
            await asyncio.to_thread(bridge.stop)
        view: LiveView | None = app.state.live
        if view is None:
            return
        app.state.live = None
        if os.environ.get(ENV_ADDRESS) == view.receiver_address:
            del os.environ[ENV_ADDRESS]
        if os.environ.get(ENV_SECRET) == getattr(app.state, "live_secret", None):
            del os.environ[ENV_SECRET]
        await asyncio.to_thread(view.stop)
        client = getattr(app.state, "live_http", None)
        if client is not None:
            await client.aclose()
            app.state.live_http = None

    # First to start (so workers the supervisor spawns at start-up already inherit SOFTMPC_LIVE_ADDRESS), last to
    # stop (shutdown hooks run in reverse: the workers are stopped before the view).
    app.state.startup_hooks.insert(0, start_live)
    app.state.shutdown_hooks.insert(0, stop_live)
