"""Supervision end to end: real spawned workers under a real service (the diagnostic ``sleep`` kind)."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import time
from collections.abc import Iterator

import httpx
import pytest

from tests.service.conftest import Server, wait_for, wait_job


def sleep_job(c: httpx.Client, **params: object) -> dict:
    r = c.post("/jobs", json={"kind": "sleep", **params})
    assert r.status_code == 202, r.text
    assert r.headers["location"] == f"/api/v1/jobs/{r.json()['id']}"
    return r.json()


def sse_events(server: Server, job_id: int, headers: dict[str, str] | None = None) -> list[dict]:
    """Read the whole event stream of a job (it ends after the terminal status)."""
    events, cur = [], {}
    headers = {**server.headers, **(headers or {})}
    with httpx.stream("GET", f"{server.url}/api/v1/jobs/{job_id}/events", headers=headers, timeout=60) as r:
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("text/event-stream")
        for line in r.iter_lines():
            if not line:
                if cur:
                    events.append(cur)
                cur = {}
            elif line.startswith(":"):
                continue
            else:
                key, _, value = line.partition(": ")
                cur[key] = json.loads(value) if key == "data" else value
    return events


def test_sleep_job_succeeds_with_progress_metrics_log_and_events(server: Server, api: httpx.Client) -> None:
    job = sleep_job(api, seconds=1.0, steps=5)
    assert job["status"] == "queued"
    done = wait_job(api, job["id"])
    assert done["status"] == "succeeded", done
    assert done["progress"] == 1.0 and done["attempt"] == 1 and done["exit_code"] == 0
    series = api.get(f"/jobs/{job['id']}/metrics").json()
    assert series[0]["name"] == "value" and series[0]["step"] == [0, 1, 2, 3, 4]
    log = api.get(f"/jobs/{job['id']}/log").text
    assert "sleep step 5/5" in log and "succeeded" in log

    events = sse_events(server, job["id"])
    kinds = [e["event"] for e in events]
    assert kinds[0] == "status" and events[0]["data"]["status"] == "queued"
    assert "progress" in kinds and "log" in kinds
    assert kinds[-1] == "status" and events[-1]["data"]["status"] == "succeeded"
    assert kinds.index("progress") < len(kinds) - 1
    fractions = [e["data"]["fraction"] for e in events if e["event"] == "progress"]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    ids = [int(e["id"]) for e in events]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)

    # Resuming with Last-Event-ID gives exactly the events after it.
    resumed = sse_events(server, job["id"], headers={"Last-Event-ID": str(ids[2])})
    assert [int(e["id"]) for e in resumed] == ids[3:]


def test_events_stream_live_progress_then_terminal_status(server: Server, api: httpx.Client) -> None:
    job = sleep_job(api, seconds=2.0, steps=8)
    events = sse_events(server, job["id"])  # opened while the job is queued or running
    assert [e["data"]["status"] for e in events if e["event"] == "status"][-1] == "succeeded"
    progress = [e for e in events if e["event"] == "progress"]
    assert len(progress) >= 2 and all(0 < e["data"]["fraction"] <= 1 for e in progress)
    assert all(e["data"]["eta_s"] is not None for e in progress)


def test_failing_job_is_failed_with_reason_and_partial_data(server: Server, api: httpx.Client) -> None:
    job = sleep_job(api, seconds=1.0, steps=10, fail_at_step=3)
    done = wait_job(api, job["id"])
    assert done["status"] == "failed"
    assert "diagnostic failure at step 3" in done["error"]
    partial = server.data_dir / "artifacts" / "jobs" / str(job["id"]) / "partial.txt"
    assert partial.read_text().splitlines() == [f"step {i}" for i in range(4)]
    assert "Traceback" in api.get(f"/jobs/{job['id']}/log").text


def test_cancel_running_job_then_cancel_again_is_refused(server: Server, api: httpx.Client) -> None:
    job = sleep_job(api, seconds=60.0, steps=600)
    wait_for(lambda: api.get(f"/jobs/{job['id']}").json()["progress"] > 0, what="progress")
    r = api.post(f"/jobs/{job['id']}/cancel")
    assert r.status_code == 202 and r.json()["cancel_requested"] is True
    done = wait_job(api, job["id"], timeout=30)
    assert done["status"] == "cancelled"
    assert "partial results kept" in done["error"]
    partial = server.data_dir / "artifacts" / "jobs" / str(job["id"]) / "partial.txt"
    assert 0 < len(partial.read_text().splitlines()) < 600
    assert api.post(f"/jobs/{job['id']}/cancel").status_code == 409


def test_cancel_queued_job_never_starts(server: Server, api: httpx.Client) -> None:
    blockers = [sleep_job(api, seconds=30.0, steps=300) for _ in range(2)]  # occupy both workers
    queued = sleep_job(api, seconds=1.0, steps=2)
    r = api.post(f"/jobs/{queued['id']}/cancel")
    assert r.json()["status"] == "cancelled" and r.json()["attempt"] == 0
    for b in blockers:
        api.post(f"/jobs/{b['id']}/cancel")
    for b in blockers:
        assert wait_job(api, b["id"], timeout=30)["status"] == "cancelled"
    assert api.get(f"/jobs/{queued['id']}").json()["started_at"] is None


def test_sigkill_worker_fails_job_keeps_partial_data_and_next_job_runs(
    server: Server, api: httpx.Client
) -> None:
    job = sleep_job(api, seconds=60.0, steps=600)
    running = wait_for(
        lambda: (j := api.get(f"/jobs/{job['id']}").json())["pid"] and j["progress"] > 0 and j,
        what="worker pid",
    )
    wait_for(lambda: api.get(f"/jobs/{job['id']}/metrics").json(), what="metric points flushed")
    os.kill(running["pid"], signal.SIGKILL)
    done = wait_job(api, job["id"], timeout=30)
    assert done["status"] == "failed"
    assert "SIGKILL" in done["error"] and done["exit_code"] == -9
    partial = server.data_dir / "artifacts" / "jobs" / str(job["id"]) / "partial.txt"
    assert partial.read_text().startswith("step 0\n")
    assert api.get(f"/jobs/{job['id']}/metrics").json()[0]["value"]  # the points flushed before the kill stay
    nxt = sleep_job(api, seconds=0.5, steps=2)
    assert wait_job(api, nxt["id"])["status"] == "succeeded"


@pytest.fixture(scope="module")
def short_lease(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """A service of its own (1 worker, 3 s lease) for the tests that stop workers or kill the service."""
    srv = Server(tmp_path_factory.mktemp("short-lease"), lease_s=3, heartbeat_s=0.3, workers=1).start()
    yield srv
    srv.stop()


def test_silent_worker_is_lost_and_fenced_out(short_lease: Server) -> None:
    """A worker whose heartbeat stops (SIGSTOP) is declared lost from its last heartbeat; resumed, it cannot
    write any more (the attempt fence) and exits."""
    with short_lease.client() as c:
        job = sleep_job(c, seconds=60.0, steps=600)
        pid = wait_for(lambda: c.get(f"/jobs/{job['id']}").json()["pid"], what="pid")
        wait_for(lambda: c.get(f"/jobs/{job['id']}").json()["progress"] > 0, what="progress")
        os.kill(pid, signal.SIGSTOP)
        done = wait_job(c, job["id"], timeout=30)
        assert done["status"] == "lost"
        assert "no heartbeat" in done["error"] and "lease 3 s" in done["error"]
        with contextlib.suppress(ProcessLookupError):  # the supervisor may have killed it: fine too
            os.kill(pid, signal.SIGCONT)
        wait_for(lambda: not _alive(pid), timeout=15, what="the fenced-out worker to exit")
        after = c.get(f"/jobs/{job['id']}").json()
        assert after["status"] == "lost" and after["progress"] == done["progress"]
        nxt = sleep_job(c, seconds=0.3, steps=1)
        assert wait_job(c, nxt["id"])["status"] == "succeeded"


def test_sigkill_service_then_restart_resolves_running_and_resumes_queue(short_lease: Server) -> None:
    srv = short_lease
    with srv.client() as c:
        running = sleep_job(c, seconds=60.0, steps=600)
        queued = sleep_job(c, seconds=0.5, steps=2)
        wait_for(lambda: c.get(f"/jobs/{running['id']}").json()["progress"] > 0, what="progress")
        worker_pid = c.get(f"/jobs/{running['id']}").json()["pid"]
    srv.kill()  # SIGKILL mid-job
    # The orphaned worker notices its parent is gone and exits on its own.
    wait_for(lambda: not _alive(worker_pid), timeout=15, what="orphan worker exit")
    with srv.db() as con:
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert (
            con.execute("SELECT status FROM jobs WHERE id = ?", (running["id"],)).fetchone()[0] == "running"
        )
    srv.start()  # the same data directory, a new service
    with srv.client() as c:
        lost = c.get(f"/jobs/{running['id']}").json()
        assert lost["status"] == "lost" and "service restarted" in lost["error"]
        assert wait_job(c, queued["id"])["status"] == "succeeded"
        assert c.get("/jobs", params={"status": "running"}).json()["total"] == 0
    with srv.db() as con:
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def test_clean_shutdown_requeues_running_jobs(short_lease: Server) -> None:
    """Ctrl-C (SIGINT) stops the service even with an event stream open (the stream ends with a retry hint),
    and puts running jobs back in the queue (their workers fenced out and stopped)."""
    srv = short_lease
    with srv.client() as c:
        job = sleep_job(c, seconds=60.0, steps=600)
        wait_for(lambda: c.get(f"/jobs/{job['id']}").json()["progress"] > 0, what="progress")
        pid = c.get(f"/jobs/{job['id']}").json()["pid"]
    streamed: list[dict] = []
    reader = threading.Thread(target=lambda: streamed.extend(sse_events(srv, job["id"])), daemon=True)
    reader.start()
    wait_for(lambda: streamed or reader.is_alive(), what="the stream to open")
    time.sleep(1.0)  # let the stream deliver a few events
    assert srv.stop() == 0  # exited by itself: not killed for hanging on the open stream
    reader.join(timeout=10)
    assert not reader.is_alive()
    assert not _alive(pid)
    with srv.db() as con:
        status, attempt, message = con.execute(
            "SELECT status, attempt, message FROM jobs WHERE id = ?", (job["id"],)
        ).fetchone()
        assert (status, attempt) == ("queued", 1) and "requeued" in message
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead for our purposes
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False
