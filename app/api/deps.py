"""Dependencies of the /api/v1 routes: the database session, the supervisor and authentication.

Authentication: when ``Settings.api_token`` is set, every /api/v1 request must carry it either as
``Authorization: Bearer <token>`` or as the cookie ``softmpc_token`` (the dashboard's session cookie; set it
HttpOnly, SameSite=Strict). Both are compared in constant time. Without a token configured (loopback only, as
Settings enforces) the API is open.
"""

from __future__ import annotations

import hmac
from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from app.api.errors import ApiError
from app.db.engine import Database
from app.jobs.supervisor import Supervisor
from app.settings import Settings

#: Name of the cookie the dashboard sets to hold the API token.
TOKEN_COOKIE = "softmpc_token"


class Unauthorized(ApiError):
    def __init__(self, detail: str) -> None:
        super().__init__(401, detail)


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
    settings: Settings = request.app.state.settings
    if not token_ok(settings, presented_token(request)):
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
