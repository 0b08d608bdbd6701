"""The dashboard's login: when an API token is configured, ask for it once and keep it in a cookie session.

The cookie (``SESSION_COOKIE``, HttpOnly, SameSite=Strict, Secure behind https) holds the token itself, so the
API's dependency (``app.api.deps``) accepts it exactly as it accepts ``Authorization: Bearer <token>``; the
browser sends it with every same-origin ``fetch`` and ``EventSource``, so the pages' JavaScript never sees the
token. Comparisons are constant-time (``hmac.compare_digest``); wrong tokens count into the API's per-client
limiter (``app.api.deps.FailureLimiter``: 429 beyond it).

:class:`RequestGuard` is the service's outermost middleware, for browsers: a request naming a Host the service
does not serve gets 421 (DNS rebinding), a state-changing request (POST, PUT, PATCH, DELETE, a WebSocket) with a
foreign ``Origin`` (or ``Sec-Fetch-Site: cross-site``) gets 403, and without a token configured (loopback) a
state-changing /api request whose body is not JSON gets 415 (no cross-site form can be JSON without CORS).
"""

from __future__ import annotations

from typing import Any
from urllib.parse import urlsplit

from fastapi import Request

try:  # the API's own name for the cookie: one definition, in the dependency that accepts it
    from app.api.deps import TOKEN_COOKIE as SESSION_COOKIE
except ImportError:  # pragma: no cover - the service's deps not importable
    SESSION_COOKIE = "softmpc_token"

#: How long a browser stays logged in (s).
SESSION_MAX_AGE_S = 7 * 24 * 3600


def token_required(request: Request) -> bool:
    return bool(request.app.state.settings.api_token)


def token_matches(request: Request, candidate: str | None) -> bool:
    """Whether ``candidate`` is the configured token (constant time); True when no token is configured. A wrong
    one counts against the client (429 once it is over the limit)."""
    from app.api.deps import check_token

    return check_token(request, [candidate] if candidate else [])


def logged_in(request: Request) -> bool:
    """A page request is allowed: no token configured, or the session cookie / bearer header carries it."""
    if not token_required(request):
        return True
    from app.api.deps import check_token

    header = request.headers.get("authorization", "")
    bearer = header[7:] if header.lower().startswith("bearer ") else None
    presented = [t for t in (request.cookies.get(SESSION_COOKIE), bearer) if t]
    return check_token(request, presented)


def safe_next(target: str | None) -> str:
    """A same-site path to go back to after logging in (never another origin: ``//host`` or ``scheme:``)."""
    if not target or not target.startswith("/") or target.startswith("//") or "\\" in target:
        return "/"
    return target


#: Methods that change nothing (never checked for Origin or content type).
SAFE_METHODS = {"GET", "HEAD", "OPTIONS"}


def _split_host(host: str) -> tuple[str, int | None]:
    """``host[:port]`` (a Host header) → (lower-case name, port or None); ``[::1]:8000`` → ("::1", 8000)."""
    try:
        parts = urlsplit(f"//{host.strip()}")
        return (parts.hostname or "").lower(), parts.port
    except ValueError:
        return "", None


def _host_name(host: str) -> str:
    return _split_host(host)[0]


def _default_port(scheme: str) -> int:
    return 443 if scheme in ("https", "wss") else 80


def foreign_origin(origin: str, host: str, scheme: str, extra_names: set[str]) -> bool:
    """Whether ``origin`` (an Origin header) is another site than the one the request's ``host`` names
    (``scheme``: the request's). A name in ``extra_names`` (Settings.allowed_hosts) is always this site."""
    try:
        o = urlsplit(origin.strip())
        o_port = o.port
    except ValueError:
        return True
    if o.scheme not in ("http", "https") or not o.hostname:
        return True  # "null" (sandboxed frames, file:) and anything else
    if o.hostname.lower() in extra_names:
        return False
    h_name, h_port = _split_host(host)
    if o.hostname.lower() != h_name:
        return True
    if o_port is None and h_port is None:
        return False  # default ports both (a TLS-terminating proxy may change the scheme in between)
    return (o_port or _default_port(o.scheme)) != (h_port or _default_port(scheme))


class RequestGuard:
    """ASGI middleware: Host, Origin and (no-token mode) content-type checks; see the module docstring."""

    def __init__(self, app: Any, settings: Any) -> None:
        self.app, self.settings = app, settings
        self.names: set[str] | None = settings.host_names
        self.extra = {h.strip().lower() for h in settings.allowed_hosts.split(",") if h.strip()}

    async def _refuse(self, scope: Any, receive: Any, send: Any, status: int, detail: str) -> None:
        if scope["type"] == "websocket":
            await receive()  # websocket.connect
            await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})
            return
        from app.api.errors import problem

        await problem(status, detail, instance=scope.get("path", ""))(scope, receive, send)

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        host = headers.get("host", "")
        if self.names is not None and _host_name(host) not in self.names:
            await self._refuse(
                scope, receive, send, 421, f"this service does not answer for Host {host[:100]!r}"
            )
            return
        method = scope.get("method", "GET")
        if scope["type"] == "websocket" or method not in SAFE_METHODS:
            origin = headers.get("origin")
            scheme = scope.get("scheme", "http")
            if origin is not None and foreign_origin(origin, host, scheme, self.extra):
                await self._refuse(scope, receive, send, 403, "cross-site request refused (foreign Origin)")
                return
            if headers.get("sec-fetch-site") == "cross-site":
                await self._refuse(scope, receive, send, 403, "cross-site request refused (Sec-Fetch-Site)")
                return
            if (
                scope["type"] == "http"
                and not self.settings.api_token
                and scope.get("path", "").startswith("/api/")
            ):
                ctype = headers.get("content-type", "").split(";")[0].strip().lower()
                has_body = headers.get("content-length", "0").strip() not in ("", "0") or (
                    "transfer-encoding" in headers
                )
                is_json = ctype == "application/json" or (
                    ctype.startswith("application/") and ctype.endswith("+json")
                )
                if (ctype and not is_json) or (has_body and not ctype):
                    await self._refuse(
                        scope,
                        receive,
                        send,
                        415,
                        "state-changing requests must send JSON (content-type application/json)",
                    )
                    return
        await self.app(scope, receive, send)
