"""One local Ray (2 CPUs) for the whole session, shut down at the end; a supervised job service on a temp DB."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

ray = pytest.importorskip("ray")

TERMINAL = {"succeeded", "failed", "cancelled", "lost"}
#: How long a test waits for a job before it calls the job hung. The tests are bound by work (small jobs, no timed
#: assertions); this is only a safety net, generous enough to hold with the machine at twice the load of a
#: whole-suite run (the slowest job here, a 4-trial sweep, took ~150 s under load; CI stops at 90 min).
JOB_DEADLINE_S = 900.0
#: The same for a condition that follows a job's end (its Ray tasks gone after a cancel).
AFTERMATH_S = 120.0


@pytest.fixture(scope="session")
def ray_address() -> Iterator[str]:
    from app.jobs.ray_executor import connect

    address = connect(None, num_cpus=2)
    yield address
    ray.shutdown()


@pytest.fixture
def supervisor(tmp_path: Path, ray_address: str) -> Iterator[Any]:
    from app.db.engine import Database
    from app.db.migrate import upgrade
    from app.jobs.supervisor import Supervisor
    from app.settings import Settings

    settings = Settings(
        data_dir=tmp_path,
        device="cpu",
        workers=1,
        live=False,
        heartbeat_s=0.5,
        lease_s=30,
        executor="ray",
        ray_address=ray_address,
    )
    upgrade(settings.db_url)
    db = Database(settings.db_url)
    sup = Supervisor(db, settings, poll_s=0.1)
    sup.start()
    yield sup
    sup.stop()
    db.dispose()


def wait_job(sup: Any, job_id: int, timeout: float = JOB_DEADLINE_S, on_poll: Any = None) -> Any:
    """Poll the job until it is terminal; returns (status, error). Never accepts a job left running."""
    from app.db.models import Job

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with sup.db.read() as s:
            job = s.get(Job, job_id)
            assert job is not None
            status, error = job.status, job.error
        if status in TERMINAL:
            return status, error
        if on_poll is not None:
            on_poll(status)
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} still {status} after {timeout} s")


def request_cancel(sup: Any, job_id: int) -> None:
    """Ask for a job's cancel the way ``POST /jobs/{id}/cancel`` does for a running job, and wake the supervisor."""
    from app.db.models import Job

    with sup.db.write() as s:
        job = s.get(Job, job_id)
        assert job is not None
        job.cancel_requested = True
    sup.wake()
