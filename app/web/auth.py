"""The dashboard's login: when an API token is configured, ask for it once and keep it in a cookie session.

The cookie (``SESSION_COOKIE``, HttpOnly, SameSite=Strict, Secure behind https) holds the token itself, so the
API's dependency (``app.api.deps``) accepts it exactly as it accepts ``Authorization: Bearer <token>``; the
browser sends it with every same-origin ``fetch`` and ``EventSource``, so the pages' JavaScript never sees the
token. Comparisons are constant-time (``hmac.compare_digest``).
"""

from __future__ import annotations

import hmac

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
    """Whether ``candidate`` is the configured token (constant time); True when no token is configured."""
    token = request.app.state.settings.api_token
    if not token:
        return True
    if not candidate:
        return False
    return hmac.compare_digest(candidate.encode(), token.encode())


def logged_in(request: Request) -> bool:
    """A page request is allowed: no token configured, or the session cookie / bearer header carries it."""
    if not token_required(request):
        return True
    header = request.headers.get("authorization", "")
    bearer = header[7:] if header.lower().startswith("bearer ") else None
    return token_matches(request, request.cookies.get(SESSION_COOKIE)) or token_matches(request, bearer)


def safe_next(target: str | None) -> str:
    """A same-site path to go back to after logging in (never another origin: ``//host`` or ``scheme:``)."""
    if not target or not target.startswith("/") or target.startswith("//") or "\\" in target:
        return "/"
    return target
