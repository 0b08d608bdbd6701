"""The Ray executor behind the same jobs: records, progress, crash retry policy, killed workers."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from app.db.models import Dataset as DatasetRecord
from app.db.models import Job, JobEvent
from app.jobs import store
from app.jobs.ray_executor import ray_map
from core.data.format import load_dataset
from core.data.generate import generate_dataset
from tests.ray.conftest import AFTERMATH_S, request_cancel, wait_job


def _crash_first_times(arg: tuple[str, int, int]) -> int:
    """Kill this Ray worker process the first ``crashes`` times it is called (counted in files), then return."""
    marker_dir, crashes, value = arg
    n = len(os.listdir(marker_dir))
    if n < crashes:
        Path(marker_dir, f"crash{n}").write_text(str(os.getpid()))
        os._exit(1)
    return value * 2


def test_crashed_ray_worker_is_retried_once_by_policy(tmp_path: Path, ray_address: str) -> None:
    (tmp_path / "a").mkdir()
    assert ray_map(_crash_first_times, [(str(tmp_path / "a"), 1, 21)]) == [42]
    assert len(os.listdir(tmp_path / "a")) == 1  # it did crash once
    # a second crash exceeds the policy: see the killed-workers job test below (RayTaskFailed, job failed)


def _enqueue_dataset(sup: Any, **params: Any) -> int:
    with sup.db.write() as s:
        rec = DatasetRecord(
            name="ray", params=params, plant=params["plant"]["plant"], status="queued", origin="api"
        )
        s.add(rec)
        s.flush()
        job = store.enqueue(s, "dataset", params, rec)
        job_id = int(job.id)
    sup.wake()
    return job_id


def test_dataset_job_on_ray_records_the_same_dataset_as_local(supervisor: Any) -> None:
    params = {"plant": {"plant": "analytical"}, "runs": 12, "duration_s": 0.5, "seed": 5, "chunks": 3}
    job_id = _enqueue_dataset(supervisor, **params)
    status, error = wait_job(supervisor, job_id)
    assert status == "succeeded", error
    with supervisor.db.read() as s:
        job = s.get(Job, job_id)
        assert job is not None
        rec = s.get(DatasetRecord, job.record_id)
        assert rec is not None and rec.status == "succeeded" and rec.content_hash
        art = supervisor.data_dir / rec.artifact_dir
        kinds = [e.type for e in s.query(JobEvent).filter(JobEvent.job_id == job_id)]
        messages = [e.data.get("message", "") for e in s.query(JobEvent).filter(JobEvent.job_id == job_id)]
    assert "progress" in kinds and "log" in kinds
    assert any("Ray" in m for m in messages)
    ds = load_dataset(art)
    assert ds.metadata["fanout"]["engine"].startswith("ray")
    local = generate_dataset("analytical", 12, 0.5, 5)
    for a, b in zip(local.runs, ds.runs, strict=True):
        np.testing.assert_allclose(a.x_true, b.x_true, rtol=1e-9, atol=1e-9)


def _chunk_worker_pids() -> list[int]:
    """Ray worker processes running a softmpc dataset task (Ray titles them ``ray::softmpc-dataset``)."""
    pids = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            cmd = Path("/proc", d, "cmdline").read_bytes()
        except OSError:
            continue
        if cmd.startswith(b"ray::softmpc-dataset"):
            pids.append(int(d))
    return pids


def test_killed_ray_workers_leave_the_job_failed_never_running(supervisor: Any) -> None:
    params = {"plant": {"plant": "analytical"}, "runs": 4, "duration_s": 60.0, "seed": 1, "chunks": 2}
    job_id = _enqueue_dataset(supervisor, **params)
    killed: set[int] = set()

    def kill_chunk_workers(status: str) -> None:
        for pid in _chunk_worker_pids():
            if pid not in killed:
                killed.add(pid)
                os.kill(pid, 9)

    status, error = wait_job(supervisor, job_id, on_poll=kill_chunk_workers)
    assert killed, "no Ray worker ran a chunk"
    assert status == "failed"
    assert "RayTaskFailed" in error and "retry policy" in error
    deadline = time.monotonic() + AFTERMATH_S  # the record follows its job: wait for it, don't guess how long
    while True:
        with supervisor.db.read() as s:
            job = s.get(Job, job_id)
            assert job is not None and job.status == "failed"
            rec = s.get(DatasetRecord, job.record_id)
            assert rec is not None
            rec_status = rec.status
        if rec_status == "failed" or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    assert rec_status == "failed"


def test_cancelled_ray_dataset_job_is_cancelled_and_its_tasks_end(supervisor: Any) -> None:
    params = {"plant": {"plant": "analytical"}, "runs": 4, "duration_s": 60.0, "seed": 2, "chunks": 2}
    job_id = _enqueue_dataset(supervisor, **params)
    requested = False

    def cancel_once_chunks_run(status: str) -> None:
        nonlocal requested
        if not requested and _chunk_worker_pids():
            request_cancel(supervisor, job_id)
            requested = True

    status, error = wait_job(supervisor, job_id, on_poll=cancel_once_chunks_run)
    assert requested and status == "cancelled", error
    deadline = time.monotonic() + AFTERMATH_S
    while _chunk_worker_pids() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _chunk_worker_pids() == []
