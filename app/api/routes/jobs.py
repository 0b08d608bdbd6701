"""Jobs: list, item, cancel, server-sent events (resumable with Last-Event-ID), the log, the diagnostic kind."""

from __future__ import annotations

import asyncio
import re
import time
from collections.abc import AsyncIterator
from typing import Annotated, Any, Literal

from fastapi import Depends, Header, Query, Request, Response
from fastapi.responses import PlainTextResponse
from fastapi.sse import EventSourceResponse, ServerSentEvent
from sqlalchemy import func, select
from starlette.concurrency import run_in_threadpool

from app.api.deps import DbDep, ReadSessionDep, SettingsDep, SupervisorDep
from app.api.errors import ApiError, api_router
from app.api.routes.records import API, metric_series
from app.api.schemas import IdPath, JobPublic, MetricSeries, Page, SleepJobCreate, Status
from app.db.base import json_safe
from app.db.engine import Database
from app.db.models import TERMINAL, Job, JobEvent
from app.jobs import store

router = api_router(prefix="/jobs", tags=["jobs"])
#: Seconds between polls of the event table while a stream is open.
EVENT_POLL_S = 0.25
#: A stream ends after this long (the client reconnects with Last-Event-ID), so none is open forever.
MAX_STREAM_S = 600.0
MAX_LOG_BYTES = 1_000_000
#: The event-stream route's path (what StreamLimit counts).
EVENTS_PATH = re.compile(r"^/api/v1/jobs/[^/]+/events/?$")


class StreamLimit:
    """ASGI middleware: at most ``limit`` event streams open at once (``Settings.max_event_streams``); one more
    gets 429 with ``Retry-After`` before any work is done. A stream counts from its request to its last byte, so
    every way it can end (done, reconnect, client gone, shutdown) frees its place."""

    def __init__(self, app: Any, limit: int = 32) -> None:
        self.app, self.limit, self.open = app, limit, 0

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or not EVENTS_PATH.match(scope.get("path", "")):
            await self.app(scope, receive, send)
            return
        if self.open >= self.limit:
            from app.api.errors import problem

            detail = f"{self.limit} event streams are open already; retry shortly"
            await problem(429, detail, instance=scope["path"], headers={"Retry-After": "5"})(
                scope, receive, send
            )
            return
        self.open += 1
        try:
            await self.app(scope, receive, send)
        finally:
            self.open -= 1


def job_public(job: Job) -> dict[str, Any]:
    base = f"{API}/jobs/{job.id}"
    links = {"self": base, "events": f"{base}/events", "log": f"{base}/log", "cancel": f"{base}/cancel"}
    if job.record_type and job.record_id:
        links["record"] = f"{API}/{job.record_type}s/{job.record_id}"
    out = {c: getattr(job, c) for c in JobPublic.model_fields if c != "links"} | {"links": links}
    out["params"] = json_safe(out["params"] or {})
    return out


def _get(session: Any, job_id: int) -> Job:
    job = session.get(Job, job_id)
    if job is None:
        raise ApiError(404, f"job {job_id} not found")
    return job


@router.get("", response_model=Page[JobPublic], summary="List jobs")
def list_jobs(
    session: ReadSessionDep,
    status: Annotated[Status | None, Query()] = None,
    kind: Annotated[
        Literal["dataset", "model", "experiment", "pipeline", "sweep", "experiment_batch", "sleep"] | None,
        Query(),
    ] = None,
    sort: Annotated[
        Literal["id", "-id", "created_at", "-created_at", "kind", "-kind", "status", "-status"],
        Query(description="Field, '-' for descending (default: newest first)"),
    ] = "-id",
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0,
) -> dict[str, Any]:
    q = select(Job)
    if status is not None:
        q = q.where(Job.status == status)
    if kind is not None:
        q = q.where(Job.kind == kind)
    total = session.scalar(select(func.count()).select_from(q.subquery())) or 0
    col = getattr(Job, sort.lstrip("-"))
    order = [col.desc() if sort.startswith("-") else col.asc(), Job.id.desc()]
    jobs = session.scalars(q.order_by(*order).limit(limit).offset(offset)).all()
    return {"items": [job_public(j) for j in jobs], "total": total, "limit": limit, "offset": offset}


@router.post("", status_code=202, response_model=JobPublic, summary="Start a diagnostic job (kind sleep)")
def create_job(body: SleepJobCreate, db: DbDep, sup: SupervisorDep, response: Response) -> dict[str, Any]:
    with db.write() as session:
        job = store.enqueue(session, body.kind, body.model_dump(mode="json"))
        session.flush()
        out = job_public(job)
    if sup is not None:
        sup.wake()
    response.headers["Location"] = f"{API}/jobs/{out['id']}"
    return out


@router.get("/{job_id}", response_model=JobPublic, summary="One job")
def get_job(job_id: IdPath, session: ReadSessionDep) -> dict[str, Any]:
    return job_public(_get(session, job_id))


@router.post("/{job_id}/cancel", status_code=202, response_model=JobPublic, summary="Cancel a job")
def cancel_job(job_id: IdPath, db: DbDep, sup: SupervisorDep) -> dict[str, Any]:
    """A queued job is cancelled at once; a running one gets SIGTERM (graceful), then SIGKILL after a grace
    period. Cancelling a finished job is refused (409)."""
    with db.write() as session:
        job = _get(session, job_id)
        if job.status in TERMINAL:
            raise ApiError(409, f"job {job_id} is already {job.status}")
        job.cancel_requested = True
        if job.status == "queued":
            store.finish(session, job, "cancelled", error="cancelled before it started")
        session.flush()
        out = job_public(job)
    if sup is not None:
        sup.wake()
    return out


@router.get("/{job_id}/metrics", response_model=list[MetricSeries], summary="Metric series of a job")
def job_metrics(job_id: IdPath, session: ReadSessionDep) -> list[dict[str, Any]]:
    job = _get(session, job_id)
    if job.record_type and job.record_id:
        return metric_series(session, job.record_type, job.record_id)
    return metric_series(session, "job", job.id)


@router.get(
    "/{job_id}/log",
    response_class=PlainTextResponse,
    summary="The job's log (text; the last max_bytes)",
    responses={200: {"content": {"text/plain": {}}}},
)
def job_log(
    job_id: IdPath,
    session: ReadSessionDep,
    settings: SettingsDep,
    max_bytes: Annotated[int, Query(ge=1, le=MAX_LOG_BYTES)] = MAX_LOG_BYTES,
) -> PlainTextResponse:
    job = _get(session, job_id)
    data = settings.resolved_data_dir
    path = (data / (job.log_path or f"jobs/{job.id}/job.log")).resolve()
    if not path.is_relative_to(data) or not path.is_file():
        return PlainTextResponse("")
    with path.open("rb") as f:
        size = f.seek(0, 2)
        f.seek(max(0, size - max_bytes))
        text = f.read().decode("utf-8", "replace")
    return PlainTextResponse(text)


def _events_after(db: Database, job_id: int, after: int) -> tuple[list[JobEvent], str | None]:
    with db.read() as s:
        job = s.get(Job, job_id)
        status = job.status if job is not None else None
        rows = list(
            s.scalars(
                select(JobEvent)
                .where(JobEvent.job_id == job_id, JobEvent.id > after)
                .order_by(JobEvent.id)
                .limit(500)
            )
        )
        return rows, status


def _stream_start(
    job_id: IdPath,
    db: DbDep,
    last_event_id: Annotated[str | None, Header(max_length=32)] = None,
    after: Annotated[int | None, Query(ge=0, le=2**62, description="Resume after this event id")] = None,
) -> int:
    # Checked before the stream starts, so that errors are still proper 4xx responses; a short transaction
    # (a read held open for the whole stream would pin the WAL).
    with db.read() as session:
        _get(session, job_id)
    start = after or 0
    if last_event_id:
        try:
            start = max(start, min(int(last_event_id), 2**62))
        except ValueError:
            raise ApiError(422, "must be an event id (an integer)", field="header.last-event-id") from None
    return start


@router.get(
    "/{job_id}/events",
    response_class=EventSourceResponse,
    summary="Server-sent events: progress, log, status (resumable with Last-Event-ID)",
    responses={200: {"content": {"text/event-stream": {}}}},
)
async def job_events(
    job_id: IdPath, request: Request, db: DbDep, start: Annotated[int, Depends(_stream_start)]
) -> AsyncIterator[ServerSentEvent]:
    """Each event's ``id`` is its sequence number; ``event`` is progress, log or status; ``data`` is JSON.
    The stream ends after the job's terminal status event."""
    cursor = start
    shutting_down = getattr(request.app.state, "shutting_down", None)
    opened = time.monotonic()
    while True:
        if (shutting_down is not None and shutting_down.is_set()) or time.monotonic() - opened > MAX_STREAM_S:
            # The service is stopping (or the stream is old): end it; an EventSource reconnects with
            # Last-Event-ID and misses nothing.
            yield ServerSentEvent(comment="reconnect", retry=2000)
            return
        rows, status = await run_in_threadpool(_events_after, db, job_id, cursor)
        for ev in rows:
            cursor = ev.id
            yield ServerSentEvent(
                id=str(ev.id), event=ev.type, data=json_safe({**ev.data, "attempt": ev.attempt})
            )
        if not rows and status in TERMINAL:
            return
        if await request.is_disconnected():
            return
        if not rows:
            await asyncio.sleep(EVENT_POLL_S)
