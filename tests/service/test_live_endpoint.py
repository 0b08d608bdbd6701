"""``GET /api/v1/experiments/{id}/live`` (issue 18, the experiment page's live plots) against a real service with
the live view on: a real worker streams a short simulated experiment, the service keeps its frames' plot rows,
and the endpoint answers them (cost, inputs, planner timing) with ``since`` paging; 401 without the token, 404 for
an unknown experiment, 422 for a bad ``since``."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from tests.service.conftest import Server, wait_job

TOKEN = "live-endpoint-token"
#: The analytical plant and model, a tiny NEMPC population, 2 s of run time: a few seconds of work.
SHORT: dict[str, Any] = {
    "name": "live endpoint run",
    "plant": {"plant": "analytical"},
    "model": {"kind": "analytical"},
    "planner": {"planner": "nempc", "population": 8, "control_dt": 0.02, "seed": 3},
    "reference": {"kind": "steps", "targets": [[0.3, -0.2], [-0.2, 0.3]], "hold_s": 1.0},
    "duration_s": 2.0,
    "seed": 5,
}


@pytest.fixture(scope="module")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = Server(
        tmp_path_factory.mktemp("live-endpoint"), api_token=TOKEN, live="true", viser_port="0", workers="1"
    ).start()
    yield srv
    srv.stop()


def test_the_token_is_required_and_an_unknown_experiment_is_404(live_server: Server) -> None:
    r = httpx.get(f"{live_server.url}/api/v1/experiments/1/live", timeout=30)
    assert r.status_code == 401, r.text
    with live_server.client() as c:
        r = c.get("/experiments/999999/live")
        assert r.status_code == 404, r.text
        assert r.headers["content-type"].startswith("application/problem+json")
        r = c.get("/experiments/1/live", params={"since": -1})
        assert r.status_code == 422, r.text
        assert "query.since" in r.text


def test_a_run_s_frames_are_answered_as_plot_rows_with_since_paging(live_server: Server) -> None:
    with live_server.client() as c:
        r = c.post("/experiments", json=SHORT)
        assert r.status_code == 202, r.text
        exp, job = r.json()["id"], r.json()["job_id"]
        done = wait_job(c, job, timeout=300.0)
        assert done["status"] == "succeeded", done

        body = c.get(f"/experiments/{exp}/live").json()
        assert body["experiment_id"] == exp and body["live"] is True
        assert body["status"] == "succeeded" and body["state"] == "finished"
        rows = body["rows"]
        assert len(rows) >= 2, body  # ≤ 60 frames/s of the worker's stream, 100 control steps
        seqs = [row["seq"] for row in rows]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs) and body["seq"] == seqs[-1]
        ts = [row["t"] for row in rows]
        assert ts == sorted(ts) and ts[0] >= 0.0 and ts[-1] <= SHORT["duration_s"]
        for row in rows:
            assert len(row["u"]) == 4 and all(isinstance(p, float) and 0.0 <= p <= 1000.0 for p in row["u"])
            assert isinstance(row["cost"], float) and math.isfinite(row["cost"]) and row["cost"] >= 0.0
            assert row["step_time_ms"] > 0.0
            assert row["control_dt_ms"] == pytest.approx(20.0)
            assert row["plan_age_ms"] == 0.0  # simulated time: the plan is applied the moment it is made
            assert isinstance(row["deadline_misses"], int) and row["deadline_misses"] >= 0
        misses = [row["deadline_misses"] for row in rows]
        assert misses == sorted(misses)  # the run's count so far never falls

        # since: only newer rows; beyond the newest (a restarted stream) all of them again
        assert c.get(f"/experiments/{exp}/live", params={"since": body["seq"]}).json()["rows"] == []
        tail = c.get(f"/experiments/{exp}/live", params={"since": seqs[-2]}).json()["rows"]
        assert [row["seq"] for row in tail] == [seqs[-1]]
        again = c.get(f"/experiments/{exp}/live", params={"since": body["seq"] + 100}).json()["rows"]
        assert [row["seq"] for row in again] == seqs


def test_a_record_with_no_stream_answers_state_none(live_server: Server) -> None:
    from app.db.engine import Database
    from app.db.models import Experiment

    db = Database(f"sqlite:///{live_server.data_dir / 'softmpc.db'}")
    try:
        with db.write() as s:
            e = Experiment(name="never streamed", status="succeeded", plant="analytical", params={}, tags=[])
            s.add(e)
            s.flush()
            eid = e.id
    finally:
        db.dispose()
    with live_server.client() as c:
        body = c.get(f"/experiments/{eid}/live").json()
    assert body == {
        "experiment_id": eid, "status": "succeeded", "live": True, "state": "none", "seq": 0, "rows": []
    }  # fmt: skip
