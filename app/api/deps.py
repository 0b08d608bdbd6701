"""Dependencies of the /api/v1 routes: the database session, the supervisor and authentication.

Authentication: when ``Settings.api_token`` is set, every /api/v1 request must carry it either as
``Authorization: Bearer <token>`` or as the cookie ``softmpc_token`` (the dashboard's session cookie; set it
HttpOnly, SameSite=Strict). Both are compared in constant time. Without a token configured (loopback only, as
Settings enforces) the API is open.

Failed attempts are rate limited per client address (:class:`FailureLimiter`): after ``MAX_FAILURES`` wrong
tokens within ``FAILURE_WINDOW_S`` seconds, every request of that client that needs the token gets 429 (with
``Retry-After``) until the window has passed, right token or not (the dashboard's login and the /viser relay
count into the same limiter).
"""

from __future__ import annotations

import hmac
import math
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Iterator
from typing import Annotated, Any

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from app.api.errors import ApiError
from app.db.engine import Database
from app.jobs.supervisor import Supervisor
from app.settings import Settings

#: Name of the cookie the dashboard sets to hold the API token.
TOKEN_COOKIE = "softmpc_token"


#: Wrong tokens a client may present within FAILURE_WINDOW_S before it is refused (429).
MAX_FAILURES = 20
FAILURE_WINDOW_S = 60.0
#: Clients remembered at most (the oldest are forgotten first), so the limiter's memory is bounded.
MAX_CLIENTS = 10_000


class Unauthorized(ApiError):
    def __init__(self, detail: str) -> None:
        super().__init__(401, detail)


class TooManyFailures(ApiError):
    def __init__(self, retry_after_s: float) -> None:
        wait = max(1, math.ceil(retry_after_s))
        super().__init__(
            429,
            f"too many wrong tokens from this client; retry in {wait} s",
            headers={"Retry-After": str(wait)},
        )


class FailureLimiter:
    """Failed token attempts per client key, in a sliding window (thread-safe, bounded memory)."""

    def __init__(
        self,
        max_failures: int = MAX_FAILURES,
        window_s: float = FAILURE_WINDOW_S,
        max_clients: int = MAX_CLIENTS,
    ) -> None:
        self.max_failures, self.window_s, self.max_clients = max_failures, window_s, max_clients
        self._failures: OrderedDict[str, deque[float]] = OrderedDict()
        self._lock = threading.Lock()

    def retry_after(self, key: str, now: float | None = None) -> float:
        """Seconds until ``key`` may try again (0: it may now)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            q = self._failures.get(key)
            if q is None:
                return 0.0
            while q and q[0] <= now - self.window_s:
                q.popleft()
            if len(q) < self.max_failures:
                return 0.0
            return q[0] + self.window_s - now

    def failed(self, key: str, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        with self._lock:
            q = self._failures.pop(key, None) or deque(maxlen=self.max_failures)
            q.append(now)
            self._failures[key] = q
            while len(self._failures) > self.max_clients:
                self._failures.popitem(last=False)


def limiter(app: Any) -> FailureLimiter:
    """The application's limiter (one per app, shared by the API, the login and the live-view relay)."""
    lim: FailureLimiter | None = getattr(app.state, "auth_limiter", None)
    if lim is None:
        lim = app.state.auth_limiter = FailureLimiter()
    return lim


def client_key(conn: Any) -> str:
    client = getattr(conn, "client", None)
    return client.host if client is not None and client.host else "unknown"


def check_token(conn: Any, presented: list[str]) -> bool:
    """Whether one of ``presented`` is the configured token (True when none is configured), counting a wrong one
    against the client; raises :class:`TooManyFailures` (429) while the client is over the limit."""
    settings: Settings = conn.app.state.settings
    expected = settings.api_token
    if not expected:
        return True
    lim, key = limiter(conn.app), client_key(conn)
    wait = lim.retry_after(key)
    if wait > 0:
        raise TooManyFailures(wait)
    ok = False
    for candidate in presented:
        ok = hmac.compare_digest(candidate.encode(), expected.encode()) or ok
    if presented and not ok:
        lim.failed(key)
    return ok


def token_ok(settings: Settings, presented: str | None) -> bool:
    """True when no token is configured or ``presented`` equals it (constant-time comparison)."""
    expected = settings.api_token
    if not expected:
        return True
    if not presented:
        return False
    return hmac.compare_digest(presented.encode(), expected.encode())


def presented_token(request: Request) -> str | None:
    auth = request.headers.get("authorization", "")
    scheme, _, value = auth.partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    return request.cookies.get(TOKEN_COOKIE)


def require_token(request: Request) -> None:
    token = presented_token(request)
    if not check_token(request, [token] if token else []):
        raise Unauthorized(
            "a valid bearer token (Authorization: Bearer ...) or softmpc_token cookie is required"
        )


def get_database(request: Request) -> Database:
    db: Database | None = getattr(request.app.state, "db", None)
    if db is None:
        raise ApiError(503, "the database is not open yet")
    return db


def get_read_session(db: Annotated[Database, Depends(get_database)]) -> Iterator[Session]:
    """A read-only session (deferred BEGIN: never takes the write lock). Writes use ``db.write()``."""
    with db.read() as session:
        yield session


def get_supervisor(request: Request) -> Supervisor | None:
    return getattr(request.app.state, "supervisor", None)


def get_settings_dep(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


DbDep = Annotated[Database, Depends(get_database)]
ReadSessionDep = Annotated[Session, Depends(get_read_session)]
SupervisorDep = Annotated[Supervisor | None, Depends(get_supervisor)]
SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
