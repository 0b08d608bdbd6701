"""A running experiment changes over REST: its planner's weights, the planner itself, pause and pace, taken
between two steps in the worker and recorded in the time series and the record; a refused change is a 422 that
names the field and changes nothing."""

from __future__ import annotations

import csv
import io
import time
from typing import Any

import httpx

from tests.service.conftest import wait_for, wait_job

#: The analytical plant and model, 8 members, 60 s: long enough to change while it runs (it is cancelled).
LONG: dict[str, Any] = {
    "name": "live control",
    "plant": {"plant": "analytical"},
    "model": {"kind": "analytical"},
    "planner": {"planner": "nempc", "population": 8, "control_dt": 0.02, "seed": 3},
    "reference": {"kind": "steps", "targets": [[0.2, -0.1], [-0.1, 0.2]], "hold_s": 30.0},
    "seed": 5,
}


def _control(api: httpx.Client, exp_id: int, body: dict[str, Any]) -> httpx.Response:
    return api.post(f"/experiments/{exp_id}/control", json=body)


def test_a_running_experiment_takes_weight_and_planner_changes_and_records_them(api: httpx.Client) -> None:
    r = api.post("/experiments", json=LONG)
    assert r.status_code == 202, r.text
    exp, job = r.json()["id"], r.json()["job_id"]
    try:
        wait_job(api, job, {"running"}, timeout=300)
        # the worker's control channel answers once the planner is bound
        state = wait_for(
            lambda: (
                (s := api.get(f"/experiments/{exp}/control")).status_code == 200
                and s.json().get("planner")
                and s.json()
            ),
            timeout=120,
            what="the control state",
        )
        assert state["settings_version"] == 0 and state["planner"]["population"] == 8
        r = _control(api, exp, {"paused": True})
        assert r.status_code == 200, r.text
        assert r.json()["paused"] is True

        # refused: named at the field, nothing changes
        for body, field in (
            ({"planner": {"horizon": 9}}, "body.planner.horizon"),
            ({"planner": {"population": 2}}, "body.planner.population"),
            ({"planner": {"planner": "nope"}}, "body.planner.planner"),
            ({"realtime_factor": -1}, "body.realtime_factor"),
            ({"model_id": 999999}, "body.model_id"),
            ({"nothing": 1}, "body.nothing"),
        ):
            bad = _control(api, exp, body)
            assert bad.status_code == 422, (body, bad.text)
            assert bad.headers["content-type"].startswith("application/problem+json")
            assert [e["field"] for e in bad.json()["errors"]] == [field], bad.text
        assert api.get(f"/experiments/{exp}/control").json()["requested_settings_version"] == 0

        q = [0.0, 0.0, 0.0, 0.0, 0.2, 0.2, 80.0, 80.0]
        r = _control(api, exp, {"planner": {"q": q}})
        assert r.status_code == 200, r.text
        assert r.json()["requested_settings_version"] == 1 and r.json()["planner"]["q"] == q
        r = _control(
            api, exp, {"planner": {"planner": "mppi", "samples": 16}, "paused": False, "realtime_factor": 5.0}
        )
        assert r.status_code == 200, r.text
        assert r.json()["requested_settings_version"] == 2 and r.json()["planner"]["planner"] == "mppi"
        wait_for(
            lambda: api.get(f"/experiments/{exp}/control").json()["settings_version"] == 2,
            timeout=60,
            what="the switch to reach the steps",
        )
        time.sleep(0.5)  # a few rows at the new settings
    finally:
        api.post(f"/jobs/{job}/cancel")
    wait_job(api, job, timeout=120)
    rec = api.get(f"/experiments/{exp}").json()
    rows = list(csv.DictReader(io.StringIO(api.get(f"/experiments/{exp}/artifacts/timeseries.csv").text)))
    versions = [int(row["settings_version"]) for row in rows]
    planners = [row["planner"] for row in rows]
    # both changes reached the steps while paused: the first row after the resume runs with both
    assert versions[0] == 0 and versions[-1] == 2 and versions == sorted(versions)
    first = versions.index(2)
    assert set(planners[:first]) == {"nempc"} and set(planners[first:]) == {"mppi"}
    result = api.get(f"/experiments/{exp}/artifacts/result.json").json()
    events = result["meta"]["events"]
    assert [e["settings_version"] for e in events] == [1, 2]
    assert events[1]["step"] == first and events[1]["planner"] == "mppi" and events[0]["in_place"] is True
    assert rec["status"] == "cancelled"
    # once it has ended, there is nothing to change
    late = _control(api, exp, {"paused": True})
    assert late.status_code == 409 and late.headers["content-type"].startswith("application/problem+json")
