"""The worker process: runs one attempt of one job, reports progress, logs and metrics, honours cancel.

Started by the supervisor with the spawn context. It writes to the database itself, in short batched
transactions (one per flush: heartbeat + progress + events + metric points), every write fenced by
``(job id, attempt, status == running)``: once the supervisor has given up on this attempt (lost, cancelled,
requeued) the next write fails the fence and the worker exits without touching anything.

Exit codes: 0 the job reached a terminal state it recorded; 70 the parent (the service) died; 75 fenced out.
"""

from __future__ import annotations

import logging
import math
import os
import signal
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

from sqlalchemy import insert

from app.db.base import json_safe, utcnow
from app.db.engine import Database
from app.db.models import RECORD_CLASSES, Job, JobEvent, MetricPoint
from app.db.recording import NULL_REASONS, finite_point_rows, kept_summary, null_reasons
from app.jobs import store
from app.jobs.context import JobCancelled, JobContext
from core.progress import ProgressEvent
from core.version import __version__, code_revision

EXIT_PARENT_GONE = 70
EXIT_FENCED = 75
#: Progress events are sent at most this often (the last one, and the first of every stage, always).
PROGRESS_MIN_INTERVAL_S = 0.25
FLUSH_INTERVAL_S = 0.5


class ProgressThrottle:
    """Which progress events are stored as job events (and so streamed): at most one per ``min_interval_s``,
    and always the last (``fraction`` 1) and the first of every new ``stage`` (a training curriculum's stage in
    ``metrics["stage"]``), so a live curve can mark each stage at its first epoch however fast the epochs run."""

    def __init__(self, min_interval_s: float = PROGRESS_MIN_INTERVAL_S) -> None:
        self.min_interval_s = min_interval_s
        self.last_sent: float | None = None
        self.stage: float | None = None

    def admit(self, ev: ProgressEvent, now: float) -> bool:
        """``now``: a monotonic time (s). True when ``ev`` is to be sent; it then counts as the last sent."""
        stage = ev.metrics.get("stage")
        new_stage = stage is not None and stage != self.stage
        due = self.last_sent is None or now - self.last_sent >= self.min_interval_s
        if not (due or new_stage or ev.fraction >= 1.0):
            return False
        self.last_sent = now
        if stage is not None:
            self.stage = stage
        return True


@dataclass(frozen=True)
class WorkerSpec:
    """What the supervisor hands to a worker (picklable)."""

    db_url: str
    job_id: int
    attempt: int
    data_dir: str
    heartbeat_s: float
    device: str
    parent_pid: int
    torch_threads: int = 1
    #: "local" or "ray" (Settings.executor) and the Ray cluster's address (see app/jobs/ray_executor.py).
    executor: str = "local"
    ray_address: str | None = None


class _Reporter:
    """Buffers progress, log events and metric points; one fenced transaction per flush."""

    def __init__(self, db: Database, job_id: int, attempt: int, heartbeat_s: float, parent_pid: int) -> None:
        self.db, self.job_id, self.attempt = db, job_id, attempt
        self.heartbeat_s = heartbeat_s
        self.parent_pid = parent_pid
        self.lock = threading.Lock()
        self.events: list[dict[str, Any]] = []
        self.points: list[dict[str, Any]] = []
        #: series name -> why points were not stored (non-finite values), merged into the record's metrics
        self.null_reasons: dict[str, str] = {}
        self.latest: ProgressEvent | None = None
        self.throttle = ProgressThrottle()
        self.last_flush = 0.0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, name="job-reporter", daemon=True)

    def progress(self, ev: ProgressEvent) -> None:
        now = time.monotonic()
        data = json_safe(
            {"fraction": ev.fraction, "message": ev.message, "eta_s": ev.eta_s, "metrics": dict(ev.metrics)}
        )
        with self.lock:
            self.latest = ev
            if self.throttle.admit(ev, now):
                self.events.append({"type": "progress", "data": data})

    def log(self, level: str, message: str) -> None:
        with self.lock:
            self.events.append({"type": "log", "data": {"level": level, "message": message[:2000]}})

    def metric(self, record_type: str, record_id: int, name: str, step: float, value: float) -> None:
        with self.lock:
            self.points.append(
                {
                    "record_type": record_type,
                    "record_id": record_id,
                    "name": name,
                    "step": step,
                    "value": value,
                }
            )

    def _take(self) -> tuple[list[dict[str, Any]], list[dict[str, Any]], ProgressEvent | None]:
        with self.lock:
            events, points, latest = self.events, self.points, self.latest
            self.events, self.points = [], []
            return events, points, latest

    def write(
        self, session: Any, events: list[dict[str, Any]], points: list[dict[str, Any]], latest: Any
    ) -> bool:
        values: dict[str, Any] = {"heartbeat_at": utcnow()}
        if latest is not None:
            eta = latest.eta_s if latest.eta_s is None or math.isfinite(latest.eta_s) else None
            frac = float(latest.fraction) if math.isfinite(latest.fraction) else 0.0
            values.update(progress=frac, message=str(latest.message)[:500], eta_s=eta)
        if not store.fenced(session, self.job_id, self.attempt, **values):
            return False
        now = utcnow()
        if events:
            session.execute(
                insert(JobEvent),
                [{"job_id": self.job_id, "attempt": self.attempt, "created_at": now, **e} for e in events],
            )
        if points:
            # a diverging run's NaN/inf points are not stored (the value column is NOT NULL) and are counted
            points, reasons = finite_point_rows(points)
            for name, reason in reasons.items():
                self.null_reasons[name] = reason
            if points:
                session.execute(insert(MetricPoint), points)
        return True

    def flush(self) -> None:
        events, points, latest = self._take()
        with self.db.write() as session:
            ok = self.write(session, events, points, latest)
        self.last_flush = time.monotonic()
        if not ok:
            # The supervisor gave this attempt up (lost, cancelled or requeued): stop at once, write nothing.
            os._exit(EXIT_FENCED)

    def _loop(self) -> None:
        while not self.stop.wait(0.1):
            if os.getppid() != self.parent_pid:
                os._exit(EXIT_PARENT_GONE)  # the service died: a new one will resolve this attempt
            due = time.monotonic() - self.last_flush
            with self.lock:
                pending = bool(self.events or self.points)
            if due >= self.heartbeat_s or (pending and due >= FLUSH_INTERVAL_S):
                try:
                    self.flush()
                except Exception as exc:  # a busy database must not kill the job; the lease has slack
                    sys.stderr.write(f"reporter flush failed: {exc}\n")


class _EventLogHandler(logging.Handler):
    def __init__(self, reporter: _Reporter) -> None:
        super().__init__(logging.INFO)
        self.reporter = reporter

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.reporter.log(record.levelname.lower(), record.getMessage())
        except Exception:
            self.handleError(record)


def _setup_logging(log_path: Path, reporter: _Reporter, job_id: int, attempt: int) -> logging.Logger:
    log_path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    # Anything printed or any traceback from C extensions lands in the job's log too.
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    sys.stdout = os.fdopen(1, "w", buffering=1, closefd=False)
    sys.stderr = os.fdopen(2, "w", buffering=1, closefd=False)
    root = logging.getLogger()
    root.handlers.clear()
    stream = logging.StreamHandler(sys.stderr)
    stream.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root.addHandler(stream)
    root.addHandler(_EventLogHandler(reporter))
    root.setLevel(logging.INFO)
    log = logging.getLogger(f"softmpc.job.{job_id}")
    log.info("job %d attempt %d: worker pid %d, softmpc %s", job_id, attempt, os.getpid(), __version__)
    return log


def artifact_dir_for(data_dir: Path, record_type: str | None, record_id: int | None, job_id: int) -> Path:
    if record_type is None or record_id is None:
        return data_dir / "artifacts" / "jobs" / str(job_id)
    return data_dir / "artifacts" / f"{record_type}s" / str(record_id)


def run_worker(spec: WorkerSpec) -> None:
    """Entry point of the spawned process."""
    from app.jobs.kinds import KINDS
    from core.parallel import flush_denormals

    flush_denormals()  # before any thread is started: every thread of the job inherits it (core.parallel)

    db = Database(spec.db_url, pool_size=2, max_overflow=2)
    data_dir = Path(spec.data_dir)
    with db.read() as session:
        job = session.get(Job, spec.job_id)
        if job is None or job.attempt != spec.attempt or job.status != "running":
            os._exit(EXIT_FENCED)
        kind, params = job.kind, dict(job.params)
        record_type, record_id = job.record_type, job.record_id
        log_path = data_dir / (job.log_path or f"jobs/{job.id}/job.log")
    reporter = _Reporter(db, spec.job_id, spec.attempt, spec.heartbeat_s, spec.parent_pid)
    log = _setup_logging(log_path, reporter, spec.job_id, spec.attempt)
    with db.write() as session:
        if not store.fenced(session, spec.job_id, spec.attempt, pid=os.getpid(), heartbeat_at=utcnow()):
            os._exit(EXIT_FENCED)
    reporter.thread.start()  # heartbeats from here on, also while heavy imports (torch) load
    art = artifact_dir_for(data_dir, record_type, record_id, spec.job_id)
    art.mkdir(parents=True, exist_ok=True)
    device = spec.device
    if kind != "sleep":
        import torch

        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        # The cores are shared by up to `workers` jobs: oversubscribed OpenMP threads spin against each other.
        torch.set_num_threads(spec.torch_threads)
    ctx = JobContext(
        spec.job_id,
        spec.attempt,
        kind,
        params,
        record_type,
        record_id,
        data_dir,
        art,
        device,
        db,
        log,
        reporter,
        soft_cancel=KINDS[kind].soft_cancel,
        executor=spec.executor,
        ray_address=spec.ray_address,
    )

    def on_term(_sig: int, _frame: FrameType | None) -> None:
        if not ctx.cancelled.is_set():
            ctx.cancelled.set()
            if not ctx.soft_cancel:
                raise JobCancelled("cancel requested")

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the service, which decides

    status, error, result = "succeeded", None, None
    try:
        result = KINDS[kind].run(ctx)
    except JobCancelled:
        status, error = "cancelled", f"cancelled on request; {kept_summary(art)}"
        log.warning("job cancelled; partial artifacts kept in %s", art)
    except BaseException as exc:
        status, error = "failed", f"{type(exc).__name__}: {exc}"[:2000]
        log.error("job failed:\n%s", traceback.format_exc())
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # nothing interrupts the final transaction
    reporter.stop.set()
    reporter.thread.join(timeout=5)
    try:
        _finish(ctx, reporter, status, error, result or {})
    except Exception as exc:  # the results could not be stored: say so rather than die silently
        log.error("recording the results failed:\n%s", traceback.format_exc())
        _finish(
            ctx, reporter, "failed", f"could not record the results: {type(exc).__name__}: {exc}"[:2000], {}
        )
    logging.shutdown()
    sys.stdout.flush()
    os._exit(0)


def _finish(
    ctx: JobContext, reporter: _Reporter, status: str, error: str | None, result: dict[str, Any]
) -> None:
    """Results first, then the terminal status, in one fenced transaction."""
    events, points, latest = reporter._take()
    with ctx.db.write() as session:
        if not reporter.write(session, events, points, latest):
            os._exit(EXIT_FENCED)
        job = session.get(Job, ctx.job_id)
        assert job is not None
        if ctx.record_type is not None and ctx.record_id is not None:
            rec = session.get(RECORD_CLASSES[ctx.record_type], ctx.record_id)
            if rec is not None:
                rec.artifact_dir = ctx.relative(ctx.artifact_dir)
                rec.software_version = __version__
                rec.code_revision = code_revision()
                metrics = dict(result.get("metrics") or {})
                reasons = {**null_reasons(metrics), **reporter.null_reasons}
                if reasons:  # a non-finite metric is stored as null, and says why
                    metrics[NULL_REASONS] = {**metrics.get(NULL_REASONS, {}), **reasons}
                if metrics:
                    rec.metrics = json_safe({**(rec.metrics or {}), **metrics})
                for key, value in (result.get("fields") or {}).items():
                    setattr(rec, key, json_safe(value))
        job.exit_code = 0
        store.finish(session, job, status, error=error, exit_code=0)
    ctx.log.info("job %d attempt %d: %s", ctx.job_id, ctx.attempt, status)
