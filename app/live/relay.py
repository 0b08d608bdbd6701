"""Same-origin relay of the viser live view at ``/viser/`` (HTTP) and ``/viser`` (WebSocket).

viser is not ASGI, so it runs its own server on loopback and this router forwards to it:

- ``GET /viser/<path>`` → ``http://127.0.0.1:<viser port>/<path>``, asking for ``identity`` encoding (so no gzip
  ``Content-Encoding`` is ever forwarded with a decoded body); ``GET /viser`` redirects to ``/viser/``.
- ``WS /viser`` (where viser's client connects when served from ``/viser/``; ``/viser/`` works too) → viser's
  WebSocket, relaying the ``viser-v<version>`` subprotocol the client offers, binary frames both ways.

Auth: when ``Settings.api_token`` is set, each request must carry it as ``Authorization: Bearer <token>``, as
``?token=<token>`` or in the dashboard's cookie (``app.api.deps.TOKEN_COOKIE``; ``app.web.auth.SESSION_COOKIE``
too). A page request with a valid ``?token=`` sets that cookie, because viser's client drops the query string
when it opens its WebSocket. Wrong tokens count into the API's per-client limiter (429 beyond it). The
WebSocket relay refuses a foreign ``Origin`` (close 1008), so no other site's page can drive the view's
buttons through a logged-in browser. Upstream, the relay adds the service's per-start secret
(:data:`RELAY_HEADER`, ``app.state.live_secret``), without which viser answers nothing (app/live/service.py).
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
from typing import Any

import httpx
import websockets
from fastapi import APIRouter, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import PlainTextResponse, RedirectResponse, Response
from starlette.requests import HTTPConnection
from websockets.asyncio.client import connect as ws_connect
from websockets.typing import Subprotocol

try:
    from app.api.deps import TOKEN_COOKIE
except ImportError:  # pragma: no cover - the service's deps are not importable
    TOKEN_COOKIE = "softmpc_token"
try:
    from app.web.auth import SESSION_COOKIE
except ImportError:  # pragma: no cover
    SESSION_COOKIE = TOKEN_COOKIE

router = APIRouter(include_in_schema=False)
#: Header carrying the service's per-start secret to viser (only the relay sends it).
RELAY_HEADER = "x-softmpc-relay"

#: Response headers passed through from viser (everything else is dropped, Content-Encoding in particular).
PASS_HEADERS = ("content-type", "last-modified", "etag")


def presented_tokens(conn: HTTPConnection) -> list[str]:
    """Every token the request presents: bearer header, ``?token=`` and the dashboard's cookies."""
    found: list[str] = []
    scheme, _, value = conn.headers.get("authorization", "").partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        found.append(value.strip())
    if conn.query_params.get("token"):
        found.append(conn.query_params["token"])
    for name in dict.fromkeys((TOKEN_COOKIE, SESSION_COOKIE)):
        if conn.cookies.get(name):
            found.append(conn.cookies[name])
    return found


def authorized(conn: HTTPConnection) -> bool:
    """True when no token is configured, or one presented token matches it (constant-time; a wrong one counts
    against the client: ``app.api.deps.TooManyFailures`` once it is over the limit)."""
    from app.api.deps import check_token

    return check_token(conn, list(dict.fromkeys(presented_tokens(conn))))


def _upstream_headers(conn: HTTPConnection) -> dict[str, str]:
    secret = getattr(conn.app.state, "live_secret", None)
    return {RELAY_HEADER: secret} if secret else {}


def _viser_port(conn: HTTPConnection) -> int | None:
    view = getattr(conn.app.state, "live", None)
    if view is None or view.server is None:
        return None
    port: int = view.port
    return port


def _client(conn: HTTPConnection) -> httpx.AsyncClient:
    client: httpx.AsyncClient | None = getattr(conn.app.state, "live_http", None)
    if client is None:
        client = httpx.AsyncClient(timeout=10.0)
        conn.app.state.live_http = client
    return client


@router.get("/viser")
async def viser_root(request: Request) -> Response:
    query = f"?{request.url.query}" if request.url.query else ""
    return RedirectResponse(f"/viser/{query}", status_code=307)


@router.api_route("/viser/{path:path}", methods=["GET", "HEAD"])
async def viser_http(request: Request, path: str) -> Response:
    from app.api.deps import TooManyFailures

    try:
        if not authorized(request):
            return PlainTextResponse("live view: a valid token is required", status_code=401)
    except TooManyFailures as exc:
        return PlainTextResponse(exc.detail, status_code=429, headers=exc.headers)
    port = _viser_port(request)
    if port is None:
        return PlainTextResponse("the live view is off (SOFTMPC_LIVE=false) or not started", status_code=503)
    url = f"http://127.0.0.1:{port}/{path}"
    try:
        upstream = await _client(request).request(
            request.method, url, headers={"accept-encoding": "identity", **_upstream_headers(request)}
        )
    except httpx.HTTPError as exc:
        return PlainTextResponse(f"live view unreachable: {exc}", status_code=502)
    headers = {k: v for k, v in upstream.headers.items() if k.lower() in PASS_HEADERS}
    headers["cache-control"] = "no-cache"
    response = Response(upstream.content, status_code=upstream.status_code, headers=headers)
    settings = request.app.state.settings
    token = request.query_params.get("token")
    if settings.api_token and token and hmac.compare_digest(token.encode(), settings.api_token.encode()):
        response.set_cookie(
            TOKEN_COOKIE,
            token,
            httponly=True,
            samesite="strict",
            secure=request.url.scheme == "https",
            path="/",
        )
    return response


async def _pump_to_upstream(ws: WebSocket, upstream: Any) -> None:
    while True:
        msg = await ws.receive()
        if msg["type"] == "websocket.disconnect":
            return
        if msg.get("bytes") is not None:
            await upstream.send(msg["bytes"])
        elif msg.get("text") is not None:
            await upstream.send(msg["text"])


async def _pump_to_client(ws: WebSocket, upstream: Any) -> None:
    async for data in upstream:
        if isinstance(data, bytes):
            await ws.send_bytes(data)
        else:
            await ws.send_text(data)


async def viser_ws(ws: WebSocket) -> None:
    """Relay one browser WebSocket to viser's, both ways, until either side closes."""
    from app.api.deps import TooManyFailures
    from app.web.auth import foreign_origin

    origin = ws.headers.get("origin")
    if origin is not None and foreign_origin(origin, ws.headers.get("host", ""), ws.url.scheme, set()):
        await ws.close(code=1008, reason="live view: cross-site WebSocket refused")
        return
    try:
        ok = authorized(ws)
    except TooManyFailures:
        ok = False
    if not ok:
        await ws.close(code=1008, reason="live view: a valid token is required")
        return
    port = _viser_port(ws)
    if port is None:
        await ws.close(code=1013, reason="the live view is off or not started")
        return
    offered = [p for p in ws.scope.get("subprotocols", []) if p.startswith("viser-v")]
    try:
        upstream = await ws_connect(
            f"ws://127.0.0.1:{port}",
            subprotocols=[Subprotocol(p) for p in offered] or None,
            max_size=None,
            compression=None,
            open_timeout=10,
            additional_headers=_upstream_headers(ws),
        )
    except (OSError, websockets.exceptions.WebSocketException, TimeoutError):
        await ws.close(code=1011, reason="live view unreachable")
        return
    await ws.accept(subprotocol=upstream.subprotocol)
    tasks = [
        asyncio.create_task(_pump_to_upstream(ws, upstream)),
        asyncio.create_task(_pump_to_client(ws, upstream)),
    ]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        await upstream.close()
        with contextlib.suppress(RuntimeError, WebSocketDisconnect):
            await ws.close()


router.add_api_websocket_route("/viser", viser_ws)
router.add_api_websocket_route("/viser/", viser_ws)
