"""The job supervisor: a queue, ``Settings.workers`` concurrent worker processes, cancel, sweeper, recovery.

It runs as one thread in the service process. Each tick it

1. reaps workers that exited: a job still ``running`` under that attempt died without recording anything, so it
   becomes ``failed`` with the exit code or signal (its partial artifacts and metric points stay);
2. delivers cancels: SIGTERM (the worker raises ``JobCancelled`` and records ``cancelled``), then SIGKILL after
   ``cancel_grace_s``;
3. sweeps: a running job whose last heartbeat is older than ``lease_s`` becomes ``lost`` (silence is counted from
   the last heartbeat, never from the start) and its process, if it is ours, is killed;
4. starts queued jobs, oldest first, while fewer than ``workers`` run.

At start it resolves jobs a previous service left ``running`` (``lost``: "service restarted ..."); queued jobs
simply resume. At a clean shutdown running jobs are put back in the queue (the state change fences their
workers out) and the workers are stopped. One supervisor per database: an exclusive lock file next to it.
"""

from __future__ import annotations

import fcntl
import logging
import multiprocessing as mp
import os
import signal
import threading
import time
from dataclasses import dataclass
from datetime import timedelta
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import IO

from sqlalchemy import select

from app.db.base import utcnow
from app.db.engine import Database
from app.db.models import Job
from app.jobs import store
from app.jobs.worker import WorkerSpec, run_worker
from app.settings import Settings

log = logging.getLogger("softmpc.jobs")
#: How long a worker we started may take to report its pid before its lease counts (spawn + imports).
STARTUP_GRACE_S = 120.0


@dataclass
class _Running:
    process: BaseProcess
    attempt: int
    started: float
    term_sent_at: float | None = None
    kill_sent: bool = False


def describe_exit(code: int | None) -> str:
    if code is None:
        return "unknown exit"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"killed by {name} (exit code {code})"
    return f"exit code {code}"


class Supervisor:
    """Starts, watches and stops the worker processes of the jobs in ``db``."""

    def __init__(
        self,
        db: Database,
        settings: Settings,
        *,
        poll_s: float = 0.2,
        cancel_grace_s: float = 5.0,
        shutdown_grace_s: float = 5.0,
    ) -> None:
        self.db = db
        self.settings = settings
        self.data_dir = settings.resolved_data_dir
        self.poll_s = poll_s
        self.cancel_grace_s = cancel_grace_s
        self.shutdown_grace_s = shutdown_grace_s
        self.ctx = mp.get_context("spawn")
        self.running: dict[int, _Running] = {}
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock_file: IO[str] | None = None
        self._last_sweep = 0.0
        self.last_tick = 0.0
        #: With executor=ray: the cluster the job processes join (resolved at start).
        self.ray_address: str | None = None

    # -- lifecycle -------------------------------------------------------------------------------------
    def start(self) -> None:
        self._acquire_lock()
        self.recover()
        if self.settings.executor == "ray":
            from app.jobs.ray_executor import cluster_address

            self.ray_address = cluster_address(self.settings)
        self._thread = threading.Thread(target=self._loop, name="job-supervisor", daemon=True)
        self._thread.start()

    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def wake(self) -> None:
        """Look at the queue now (called after a job is created or cancelled)."""
        self._wake.set()

    def stop(self) -> None:
        """Requeue running jobs (fencing their workers out), stop the workers, release the lock."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        if self.running:
            with self.db.write() as s:
                for job_id, r in self.running.items():
                    job = s.get(Job, job_id)
                    if job is not None and job.status == "running" and job.attempt == r.attempt:
                        self._requeue(s, job, "service stopped while running; requeued")
            for r in self.running.values():
                if r.process.is_alive():
                    r.process.terminate()
            deadline = time.monotonic() + self.shutdown_grace_s
            for r in self.running.values():
                r.process.join(timeout=max(0.0, deadline - time.monotonic()))
                if r.process.is_alive():
                    r.process.kill()
                    r.process.join(timeout=2)
            self.running.clear()
        if self._lock_file is not None:
            fcntl.flock(self._lock_file, fcntl.LOCK_UN)
            self._lock_file.close()
            self._lock_file = None

    def _acquire_lock(self) -> None:
        path = self.data_dir / "supervisor.lock"
        path.parent.mkdir(parents=True, exist_ok=True)
        f = path.open("a+")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            raise RuntimeError(
                f"another softmpc service supervises the jobs of {self.data_dir} (lock {path} is held)"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        self._lock_file = f

    def recover(self) -> int:
        """Resolve jobs a previous service left running (``lost``); returns how many."""
        n = 0
        with self.db.write() as s:
            for job in s.scalars(select(Job).where(Job.status == "running")):
                store.finish(
                    s,
                    job,
                    "lost",
                    error=f"service restarted while attempt {job.attempt} was running (worker pid {job.pid}); "
                    f"{self._kept(job)}",
                )
                n += 1
        if n:
            log.warning("resolved %d job(s) left running by a previous service as lost", n)
        return n

    @staticmethod
    def _requeue(s: object, job: Job, message: str) -> None:
        from sqlalchemy.orm import Session

        assert isinstance(s, Session)
        job.status = "queued"
        job.message = message
        job.pid = None
        rec = store.record_of(s, job)
        if rec is not None:
            rec.status = "queued"
        store.add_event(s, job, "status", store.status_event(job))

    # -- the loop --------------------------------------------------------------------------------------
    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.tick()
            except Exception:  # a database hiccup must not end supervision
                log.exception("supervisor tick failed")
            self.last_tick = time.monotonic()
            self._wake.wait(self.poll_s)
            self._wake.clear()

    def tick(self) -> None:
        self._reap()
        self._deliver_cancels()
        now = time.monotonic()
        if now - self._last_sweep >= min(1.0, self.settings.lease_s / 4):
            self._sweep()
            self._last_sweep = now
        self._launch()

    def _reap(self) -> None:
        for job_id, r in list(self.running.items()):
            if r.process.is_alive():
                continue
            r.process.join(timeout=1)
            code = r.process.exitcode
            with self.db.write() as s:
                job = s.get(Job, job_id)
                if job is not None and job.attempt == r.attempt:
                    if job.status == "running":
                        # The worker died without recording a result: killed, crashed, out of memory.
                        if r.term_sent_at is not None and job.cancel_requested:
                            store.finish(s, job, "cancelled", error="cancelled on request (worker killed)",
                                         exit_code=code)  # fmt: skip
                        else:
                            store.finish(
                                s,
                                job,
                                "failed",
                                error=f"worker process died during attempt {r.attempt}: {describe_exit(code)}; "
                                f"{self._kept(job)}",
                                exit_code=code,
                            )
                    elif job.exit_code is None:
                        job.exit_code = code
            del self.running[job_id]
            log.info("job %d attempt %d: worker exited (%s)", job_id, r.attempt, describe_exit(code))

    def _deliver_cancels(self) -> None:
        if not self.running:
            return
        with self.db.read() as s:
            wanted = set(
                s.scalars(
                    select(Job.id).where(Job.id.in_(list(self.running)), Job.cancel_requested.is_(True))
                )
            )
        now = time.monotonic()
        for job_id in wanted:
            r = self.running[job_id]
            if r.term_sent_at is None:
                r.process.terminate()
                r.term_sent_at = now
            elif not r.kill_sent and now - r.term_sent_at > self.cancel_grace_s:
                r.process.kill()
                r.kill_sent = True

    def _sweep(self) -> None:
        cutoff = utcnow() - timedelta(seconds=self.settings.lease_s)
        with self.db.read() as s:  # the common case, nothing stale, takes no write lock
            if (
                s.scalar(select(Job.id).where(Job.status == "running", Job.heartbeat_at < cutoff).limit(1))
                is None
            ):
                return
        with self.db.write() as s:
            stale = s.scalars(select(Job).where(Job.status == "running", Job.heartbeat_at < cutoff)).all()
            for job in stale:
                r = self.running.get(job.id)
                if (
                    job.pid is None
                    and r is not None
                    and r.process.is_alive()
                    and time.monotonic() - r.started < STARTUP_GRACE_S
                ):
                    continue  # our worker is still starting (spawning, importing): not silent yet
                silent = (utcnow() - job.heartbeat_at).total_seconds() if job.heartbeat_at else float("nan")
                store.finish(
                    s,
                    job,
                    "lost",
                    error=f"no heartbeat for {silent:.1f} s (lease {self.settings.lease_s:g} s) during attempt "
                    f"{job.attempt}; {self._kept(job)}",
                )
                if r is not None and r.attempt == job.attempt and r.process.is_alive():
                    r.process.kill()

    def _launch(self) -> None:
        if self.settings.jobs_paused:
            return  # maintenance: jobs are accepted and wait in the queue
        while len(self.running) < self.settings.workers and not self._stop.is_set():
            with self.db.read() as s:
                if s.scalar(select(Job.id).where(Job.status == "queued").limit(1)) is None:
                    return
            with self.db.write() as s:
                job = store.claim_next(s)
                if job is None:
                    return
                job_id, attempt = job.id, job.attempt
            spec = WorkerSpec(
                db_url=self.db.url,
                job_id=job_id,
                attempt=attempt,
                data_dir=str(self.data_dir),
                heartbeat_s=self.settings.heartbeat_s,
                device=self.settings.device,
                parent_pid=os.getpid(),
                torch_threads=max(1, (os.cpu_count() or 1) // self.settings.workers),
                executor=self.settings.executor,
                ray_address=self.ray_address,
            )
            proc = self.ctx.Process(target=run_worker, args=(spec,), name=f"softmpc-job-{job_id}")
            try:
                proc.start()
            except Exception as exc:
                with self.db.write() as s:
                    failed = s.get(Job, job_id)
                    if failed is not None:
                        store.finish(s, failed, "failed", error=f"could not start a worker: {exc}")
                continue
            self.running[job_id] = _Running(proc, attempt, time.monotonic())
            log.info("job %d attempt %d: worker pid %s", job_id, attempt, proc.pid)

    def _kept(self, job: Job) -> str:
        """What the interrupted job left in its artifact directory (files kept, or nothing), never assumed."""
        from app.db.recording import kept_summary
        from app.jobs.worker import artifact_dir_for

        return kept_summary(
            artifact_dir_for(self.settings.resolved_data_dir, job.record_type, job.record_id, job.id)
        )

    def log_path(self, job: Job) -> Path | None:
        return (self.data_dir / job.log_path) if job.log_path else None
