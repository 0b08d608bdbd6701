"""Schemathesis over the OpenAPI spec (no 5xx, no schema violation) and the load test."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

from app.db.recording import record
from tests.service.conftest import Server, wait_job

ST = Path(sys.executable).parent / "schemathesis"
#: The fuzzer's work is bounded by its examples (``--max-examples`` per operation, a fixed seed, the coverage
#: phase's deterministic cases), not by the clock: these are only safety nets against a hang, generous enough for
#: a machine at twice the load of a whole-suite run (the run took up to ~240 s there, CI stops at 90 min).
RUN_SAFETY_NET_S = 1800
REQUEST_SAFETY_NET_S = 180


def test_schemathesis_finds_no_server_error_and_no_schema_violation(
    tmp_path: Path, artifacts_dir: Path
) -> None:
    """Bounded examples per operation (6), fixed seed, no time bound but a safety net (:data:`RUN_SAFETY_NET_S`),
    against a service that queues jobs but starts none (a fuzzer's valid POST /pipelines would otherwise run a
    whole reproduce). The event stream is left out: for an existing job it stays open until the job ends, which a
    fuzzer cannot wait for (tests/service/test_jobs.py covers it)."""
    data = tmp_path / "data"
    with record("dataset", params={"plant": "rig"}, seed=1, data_dir=data, tags=["x"]) as rec:
        (rec.artifact_dir / "metadata.json").write_text("{}")  # something for the artifact routes to find
    srv = Server(data, workers=1, jobs_paused="true").start()
    try:
        r = subprocess.run(
            [str(ST), "run", f"{srv.url}/openapi.json", "--checks", "not_a_server_error,response_schema_conformance",
             "--max-examples", "6", "--seed", "20211", "--workers", "1", "--generation-database", "none",
             "--phases", "coverage,fuzzing", "--request-timeout", str(REQUEST_SAFETY_NET_S),
             "--exclude-path-regex", ".*/events$",
             "--no-color", "--report", "junit", "--report-junit-path", str(artifacts_dir / "schemathesis.xml")],
            capture_output=True, text=True, timeout=RUN_SAFETY_NET_S, cwd=tmp_path,  # its cache stays out of the tree
        )  # fmt: skip
        assert r.returncode == 0, r.stdout[-8000:] + r.stderr[-2000:]
        assert "Tested:" in r.stdout
    finally:
        srv.stop()
    assert "Traceback" not in srv.log.read_text()


@pytest.mark.slow
def test_load_8_readers_2_metric_writers_30s(server: Server, artifacts_dir: Path) -> None:
    """8 concurrent clients list and read records while 2 jobs write metrics for 30 s: no error, no "database
    is locked". The latency percentiles go to test-artifacts/service-load.json (no timing assertion)."""
    srv = server
    ids = []
    for i in range(10):  # records made the way the CLI makes them, while the service runs
        with record(
            "dataset", params={"plant": "rig", "i": i}, seed=i, data_dir=srv.data_dir, tags=["load"]
        ) as rec:
            rec.add_series("x", [(k, k * 0.5) for k in range(50)])
            rec.set(plant="rig", runs=1, duration_s=1.0)
        ids.append(rec.id)
    log_before = srv.log.stat().st_size
    duration = 30.0
    latencies: list[float] = []
    errors: list[str] = []
    lock = threading.Lock()
    with srv.client() as c:
        writers = [
            c.post(
                "/jobs", json={"kind": "sleep", "seconds": duration, "steps": 300, "metrics_per_step": 50}
            ).json()
            for _ in range(2)
        ]
        for w in writers:
            wait_job(c, w["id"], statuses={"running"}, timeout=60)
    stop_at = time.monotonic() + duration
    paths = ["/datasets?limit=20", "/datasets/{id}", "/datasets/{id}/metrics", "/jobs?limit=20",
             "/jobs/{job}", "/datasets?tag=load&sort=-id&limit=5"]  # fmt: skip

    def client(k: int) -> None:
        n = 0
        with srv.client() as cl:
            while time.monotonic() < stop_at:
                path = paths[n % len(paths)].format(id=ids[(n + k) % len(ids)], job=writers[n % 2]["id"])
                t0 = time.perf_counter()
                try:
                    r = cl.get(path)
                    dt = time.perf_counter() - t0
                    with lock:
                        latencies.append(dt)
                        if r.status_code != 200:
                            errors.append(f"{path}: {r.status_code} {r.text[:200]}")
                except httpx.HTTPError as exc:
                    with lock:
                        errors.append(f"{path}: {exc!r}")
                n += 1

    threads = [threading.Thread(target=client, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    with srv.client() as c:
        done = [wait_job(c, w["id"], timeout=60) for w in writers]
        points = [len(c.get(f"/jobs/{w['id']}/metrics").json()[0]["value"]) for w in writers]
    log = srv.log.read_bytes()[log_before:].decode(errors="replace")
    assert errors == []
    assert "database is locked" not in log and "Traceback" not in log
    assert [d["status"] for d in done] == ["succeeded", "succeeded"]
    assert points == [15000, 15000]
    q = statistics.quantiles(latencies, n=100)
    figures = {
        "requests": len(latencies),
        "duration_s": duration,
        "throughput_rps": len(latencies) / duration,
        "p50_ms": q[49] * 1e3,
        "p95_ms": q[94] * 1e3,
        "p99_ms": q[98] * 1e3,
        "max_ms": max(latencies) * 1e3,
        "metric_points_written": sum(points),
        "clients": 8,
        "writer_jobs": 2,
    }
    (artifacts_dir / "service-load.json").write_text(json.dumps(figures, indent=2))
    print("\nload:", json.dumps(figures))
