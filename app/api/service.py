"""Start-up and shutdown of the service's records and jobs, and their readiness checks.

At start: open the database (SQLite pragmas), migrate it to head (``Settings.migrate_on_start``, the default)
or refuse to start when its schema is not at head, then start the job supervisor (which resolves jobs a
previous run left ``running`` and resumes the queue). At shutdown: requeue running jobs, stop the workers.
"""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any

from fastapi import FastAPI
from sqlalchemy import text
from starlette.concurrency import run_in_threadpool

from app.db.engine import Database
from app.db.migrate import ensure_schema, schema_status
from app.jobs.supervisor import Supervisor
from app.settings import Settings

log = logging.getLogger("softmpc.service")


def open_database(settings: Settings) -> Database:
    """The service's database, at head (migrated or checked, per ``migrate_on_start``)."""
    settings.resolved_data_dir.mkdir(parents=True, exist_ok=True)
    db = Database(settings.db_url, pool_size=10, max_overflow=10, pool_timeout=30)
    try:
        ensure_schema(db.engine, migrate=settings.migrate_on_start)
    except Exception:
        db.dispose()
        raise
    return db


def _watch_exit_signals(app: FastAPI) -> None:
    """Set ``app.state.shutting_down`` as soon as SIGINT/SIGTERM arrives (before uvicorn waits for open
    connections): the event streams end then, instead of keeping Ctrl-C waiting for their jobs to finish."""
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous = signal.getsignal(sig)
        if not callable(previous):
            continue

        def handler(signum: int, frame: FrameType | None, previous: Callable[..., Any] = previous) -> None:
            app.state.shutting_down.set()
            previous(signum, frame)

        signal.signal(sig, handler)


async def startup(app: FastAPI) -> None:
    settings: Settings = app.state.settings
    app.state.shutting_down = threading.Event()
    _watch_exit_signals(app)
    db = await run_in_threadpool(open_database, settings)
    app.state.db = db
    supervisor = Supervisor(db, settings)
    await run_in_threadpool(supervisor.start)
    app.state.supervisor = supervisor
    log.info("records in %s; supervising up to %d concurrent job(s)", settings.db_url, settings.workers)


async def shutdown(app: FastAPI) -> None:
    if getattr(app.state, "shutting_down", None) is not None:
        app.state.shutting_down.set()
    supervisor: Supervisor | None = getattr(app.state, "supervisor", None)
    if supervisor is not None:
        await run_in_threadpool(supervisor.stop)
        app.state.supervisor = None
    db: Database | None = getattr(app.state, "db", None)
    if db is not None:
        db.dispose()
        app.state.db = None


def register_readiness(app: FastAPI) -> None:
    checks = app.state.readiness_checks

    def database() -> str:
        db: Database | None = getattr(app.state, "db", None)
        if db is None:
            return "not open"
        with db.read() as s:
            s.execute(text("SELECT 1"))
        return "ok"

    def schema() -> str:
        db: Database | None = getattr(app.state, "db", None)
        return "not open" if db is None else schema_status(db.engine)

    def supervisor() -> str:
        sup: Supervisor | None = getattr(app.state, "supervisor", None)
        if sup is None:
            return "not started"
        return "ok" if sup.alive() else "supervisor thread is not running"

    checks["database"] = database
    checks["schema"] = schema
    checks["supervisor"] = supervisor
