"""Job state transitions shared by the API, the supervisor and the workers (all inside a caller's transaction)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.db.base import utcnow
from app.db.models import RECORD_CLASSES, TERMINAL, Job, JobEvent

#: What marks a database error's text (driver exception names, SQLAlchemy's statement echo and its help link):
#: none of it is for users (it names tables and columns and may quote the statement and its parameters).
_DB_ERROR = re.compile(
    r"\(?\b(?:sqlite3\.|sqlalchemy\.(?:exc\.)?)?(?:IntegrityError|OperationalError|DatabaseError|"
    r"ProgrammingError|DataError|InterfaceError|InternalError|NotSupportedError|StatementError|"
    r"PendingRollbackError)\b|\[SQL:|\[parameters:|sqlalche\.me|constraint failed|no such (?:table|column)"
)
DB_ERROR_TEXT = "a database error (details in the job log)"


def public_error(error: str | None) -> str | None:
    """``error`` as a user may see it: the text of a database error (SQL, tables, parameters) is replaced by
    :data:`DB_ERROR_TEXT`, keeping what came before it (``"could not record the results: "``)."""
    if error is None:
        return None
    m = _DB_ERROR.search(error)
    if m is None:
        return error
    prefix = error[: m.start()].rstrip(" (")
    return f"{prefix} {DB_ERROR_TEXT}" if prefix else DB_ERROR_TEXT


def add_event(session: Session, job: Job, type_: str, data: dict[str, Any]) -> None:
    session.add(JobEvent(job_id=job.id, attempt=job.attempt, type=type_, data=data, created_at=utcnow()))


def status_event(job: Job) -> dict[str, Any]:
    return {
        "status": job.status,
        "attempt": job.attempt,
        "error": job.error,
        "exit_code": job.exit_code,
        "progress": job.progress,
    }


def record_of(session: Session, job: Job) -> Any | None:
    if job.record_type is None or job.record_id is None:
        return None
    return session.get(RECORD_CLASSES[job.record_type], job.record_id)


def enqueue(session: Session, kind: str, params: dict[str, Any], record: Any | None = None) -> Job:
    """A queued job for ``record`` (flushed, so both have ids); the record links back through ``job_id``."""
    job = Job(kind=kind, status="queued", params=params, created_at=utcnow())
    if record is not None:
        job.record_type = record.record_type
        job.record_id = record.id
    session.add(job)
    session.flush()
    job.log_path = str(Path("jobs") / str(job.id) / "job.log")
    if record is not None:
        record.job_id = job.id
    add_event(session, job, "status", status_event(job))
    return job


def finish(
    session: Session, job: Job, status: str, *, error: str | None = None, exit_code: int | None = None
) -> None:
    """Move ``job`` (and its record) to terminal ``status`` and emit the status event. ``error`` is stored as
    :func:`public_error` gives it (never SQL)."""
    assert status in TERMINAL
    error = public_error(error)
    now = utcnow()
    job.status = status
    job.error = error
    job.finished_at = now
    if exit_code is not None:
        job.exit_code = exit_code
    if status == "succeeded":
        job.progress = 1.0
        job.eta_s = 0.0
    rec = record_of(session, job)
    if rec is not None and rec.status not in TERMINAL:
        rec.status = status
        rec.error = error
        rec.finished_at = now
    add_event(session, job, "status", status_event(job))


def claim_next(session: Session) -> Job | None:
    """Take the oldest queued job: running, attempt + 1, fresh heartbeat. None when the queue is empty."""
    job = session.scalars(select(Job).where(Job.status == "queued").order_by(Job.id).limit(1)).first()
    if job is None:
        return None
    now = utcnow()
    job.status = "running"
    job.attempt += 1
    job.started_at = now
    job.heartbeat_at = now
    job.finished_at = None
    job.error = None
    job.exit_code = None
    job.pid = None
    rec = record_of(session, job)
    if rec is not None:
        rec.status = "running"
        rec.started_at = rec.started_at or now
    add_event(session, job, "status", status_event(job))
    return job


def fenced(session: Session, job_id: int, attempt: int, **values: Any) -> bool:
    """UPDATE the job only while it is still running under ``attempt``; False when fenced out."""
    result = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.attempt == attempt, Job.status == "running")
        .values(**values)
        .execution_options(synchronize_session=False)
    )
    return bool(getattr(result, "rowcount", 0))
