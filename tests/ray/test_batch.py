"""Experiment batches: seeds × rig instances × controller settings fanned out on Ray, aggregated with 95 % CIs."""

from __future__ import annotations

import json
import math
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from app.jobs import store
from core.experiments.batch import aggregate, expand, t95
from tests.ray.conftest import JOB_DEADLINE_S, wait_job

finite = st.floats(-1e3, 1e3, allow_nan=False)


@given(st.lists(finite, min_size=1, max_size=40))
@settings(max_examples=80, deadline=None)
def test_aggregate_mean_std_and_interval(values: list[float]) -> None:
    rows = [{"g": "a", "m": v} for v in values]
    (row,) = aggregate(rows, ["g"], ["m"])
    s = row["m"]
    n = len(values)
    assert s["n"] == n and row["runs"] == n
    assert min(values) - 1e-9 <= s["mean"] <= max(values) + 1e-9
    lo, hi = s["ci95"]
    if n < 3:  # too few for an interval, and it says so
        assert math.isnan(lo) and math.isnan(hi) and s["ci_method"] is None and "n < 3" in s["ci_note"]
    elif min(values) >= 0:  # a non-negative statistic (errors, ITAE): a bootstrap, never below zero
        assert s["ci_method"] == "bootstrap" and min(values) <= lo <= hi <= max(values)
    else:  # signed: Student t
        assert s["ci_method"] == "t"
        assert math.isclose(hi - s["mean"], s["mean"] - lo, rel_tol=1e-9, abs_tol=1e-9)
        assert math.isclose(hi - lo, 2 * t95(n - 1) * s["std"] / math.sqrt(n), rel_tol=1e-9, abs_tol=1e-9)
    shifted = aggregate([{"g": "a", "m": v + 10.0} for v in values], ["g"], ["m"])[0]["m"]
    if n > 1:
        assert math.isclose(shifted["std"], s["std"], rel_tol=1e-6, abs_tol=1e-6)


def test_aggregate_groups_skips_non_finite_and_single_runs_have_no_interval() -> None:
    rows = [{"g": 1, "m": 1.0}, {"g": 1, "m": float("nan")}, {"g": 1, "m": 3.0}, {"g": 2, "m": 5.0}]
    by_group = {r["g"]: r for r in aggregate(rows, ["g"], ["m"])}
    assert by_group[1]["runs"] == 3 and by_group[1]["m"]["n"] == 2 and by_group[1]["m"]["mean"] == 2.0
    assert by_group[2]["m"]["mean"] == 5.0 and math.isnan(by_group[2]["m"]["std"])
    assert t95(1) > t95(10) > t95(1000) == 1.96


def test_expand_is_the_full_grid() -> None:
    items = expand([0, 1, 2], [None, 7], {"a": {"population": 32}, "b": {}})
    assert len(items) == 12
    assert {(i.seed, i.instance_seed, i.label) for i in items} == {
        (s, k, c) for s in (0, 1, 2) for k in (None, 7) for c in ("a", "b")
    }


def test_batch_job_on_ray_fans_out_and_aggregates(supervisor: Any) -> None:
    from core.experiments.spec import ExperimentSpec

    base = ExperimentSpec.model_validate({"plant": {"plant": "rig"}, "duration_s": 0.3})
    params = {  # what POST /experiment-batches enqueues
        "seeds": [0, 1],
        "instance_seeds": [None, 5],
        "controllers": {"small": {"population": 32, "control_dt": 0.02}},
        "experiment": base.model_dump(mode="json"),
    }
    with supervisor.db.write() as s:
        job_id = int(store.enqueue(s, "experiment_batch", params).id)
    supervisor.wake()
    status, error = wait_job(supervisor, job_id, timeout=JOB_DEADLINE_S)
    assert status == "succeeded", error
    out = json.loads((supervisor.data_dir / "artifacts" / "jobs" / str(job_id) / "batch.json").read_text())
    rows, table = out["rows"], out["table"]
    assert {(r["seed"], r["instance_seed"]) for r in rows} == {(0, None), (0, 5), (1, None), (1, 5)}
    assert len(rows) == 4
    assert len(table) == 2 and all(g["runs"] == 2 and g["itae"]["n"] == 2 for g in table)
    for g in table:
        vals = [r["itae"] for r in rows if r["instance_seed"] == g["instance_seed"]]
        assert math.isclose(g["itae"]["mean"], sum(vals) / 2)
        assert "n < 3" in g["itae"]["ci_note"] and g["itae"]["ci95"] == [None, None]  # two runs: no interval
