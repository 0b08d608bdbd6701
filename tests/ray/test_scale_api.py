"""Sweeps and experiment batches over REST, against a real service (uvicorn, spawned workers, SQLite) whose jobs
fan out on the session's local Ray (2 CPUs)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.ray.conftest import JOB_DEADLINE_S
from tests.service.conftest import Server, wait_job

TOKEN = "scale-token"


@pytest.fixture(scope="module")
def api(tmp_path_factory: pytest.TempPathFactory, ray_address: str) -> Iterator[httpx.Client]:
    srv = Server(
        tmp_path_factory.mktemp("scale"), api_token=TOKEN, workers=2, executor="ray", ray_address=ray_address
    ).start()
    try:
        with srv.client() as c:
            yield c
    finally:
        srv.stop()
    assert "Traceback" not in srv.log.read_text()


def _problem(r: httpx.Response, status: int, field: str) -> dict[str, Any]:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    body = r.json()
    assert any(e["field"].startswith(field) for e in body["errors"]), body
    return body


@pytest.mark.slow
def test_sweep_and_batch_through_rest_run_to_success_with_their_trials_and_table(api: httpx.Client) -> None:
    ds = api.post("/datasets", json={"plant": "analytical", "runs": 4, "duration_s": 3.0, "seed": 0})
    assert ds.status_code == 202, ds.text
    ds_id = ds.json()["id"]
    assert wait_job(api, ds.json()["job_id"], timeout=JOB_DEADLINE_S)["status"] == "succeeded"

    r = api.post("/sweeps", json={"dataset_id": ds_id, "trials": 4, "concurrency": 2, "population": 64,
                                  "max_generation_ms": 1e4})  # fmt: skip
    assert r.status_code == 202, r.text
    sweep_id = r.json()["id"]
    assert r.headers["location"] == f"/api/v1/sweeps/{sweep_id}"
    assert r.json()["job"]["kind"] == "sweep" and r.json()["trials"] == []
    b = api.post("/experiment-batches", json={
        "plant": "rig", "seeds": [0, 1], "instance_seeds": [None, 5],
        "controllers": {"small": {"population": 32, "control_dt": 0.02}}, "duration_s": 0.3,
    })  # fmt: skip
    assert b.status_code == 202, b.text
    batch_id = b.json()["id"]
    assert b.json()["job"]["params"]["controllers"] == {"small": {"population": 32, "control_dt": 0.02}}

    assert wait_job(api, sweep_id, timeout=JOB_DEADLINE_S)["status"] == "succeeded"
    sweep = api.get(f"/sweeps/{sweep_id}").json()
    trials = sweep["trials"]
    assert len(trials) == 4 and sweep["summary"]["trials"] == 4
    best = [t for t in trials if t["best"]]
    assert (
        len(best) == 1 and sweep["best_model_id"] == best[0]["model_id"] == sweep["summary"]["best_model_id"]
    )
    done = [t for t in trials if t["status"] == "succeeded"]
    assert best[0]["objective"] == min(t["objective"] for t in done)
    scored = [t["objective"] for t in trials if t["objective"] is not None]
    assert scored == sorted(scored) and trials[0]["objective"] is not None  # sorted by objective
    assert set(sweep["hyper_parameters"]) == {"hidden", "depth", "lr", "dropout", "curriculum"}
    assert all(set(t["params"]) == set(sweep["hyper_parameters"]) for t in trials)
    model = api.get(best[0]["links"]["model"].removeprefix("/api/v1")).json()
    assert "best" in model["tags"] and f"sweep-job-{sweep_id}" in model["tags"]
    listing = api.get("/sweeps", params={"status": "succeeded"}).json()
    assert [s["id"] for s in listing["items"]] == [sweep_id] and listing["total"] == 1
    assert listing["items"][0]["summary"]["best_model_id"] == best[0]["model_id"]

    assert wait_job(api, batch_id, timeout=JOB_DEADLINE_S)["status"] == "succeeded"
    batch = api.get(f"/experiment-batches/{batch_id}").json()
    rows, table = batch["rows"], batch["table"]
    assert {(r["seed"], r["instance_seed"]) for r in rows} == {(0, None), (0, 5), (1, None), (1, 5)}
    assert batch["summary"] == {"experiments": 4, "groups": 2}
    assert len(table) == 2
    for g in table:
        vals = [r["itae"] for r in rows if r["instance_seed"] == g["instance_seed"]]
        assert g["label"] == "small" and g["itae"]["n"] == 2
        assert math.isclose(g["itae"]["mean"], sum(vals) / 2)
        assert g["itae"]["ci95"] == [None, None] and "n < 3" in g["itae"]["ci_note"]  # two runs: no interval
    assert [x["id"] for x in api.get("/experiment-batches").json()["items"]] == [batch_id]


def test_bad_requests_are_problems_naming_the_field(api: httpx.Client, tmp_path: Path) -> None:
    _problem(api.post("/sweeps", json={"dataset_id": 1, "foo": 1}), 422, "body.foo")
    _problem(api.post("/sweeps", json={"dataset_id": 1, "trials": 0}), 422, "body.trials")
    _problem(
        api.post("/sweeps", json={"dataset_id": 1, "max_generation_ms": -1}), 422, "body.max_generation_ms"
    )
    _problem(api.post("/sweeps", json={"trials": 2}), 422, "body.dataset_id")
    _problem(api.post("/sweeps", json={"dataset_id": 987654}), 404, "body.dataset_id")
    _problem(api.post("/experiment-batches", json={"seeds": [0, 0]}), 422, "body.seeds")
    _problem(
        api.post("/experiment-batches", json={"controllers": {"bad label": {}}}), 422, "body.controllers"
    )
    _problem(
        api.post("/experiment-batches", json={"controllers": {"a": {"population": 0}}}),
        422,
        "body.controllers.a.population",
    )
    _problem(api.post("/experiment-batches", json={"model_id": 987654}), 404, "body.model.id")
    r = api.post("/experiment-batches", json={"plant": "analytical", "instance_seeds": [3]})
    assert r.status_code == 422 and "instance_seeds" in r.json()["detail"]
    assert api.get("/sweeps/987654").status_code == 404
    ds = api.post("/datasets", json={"plant": "analytical", "runs": 1, "duration_s": 0.5})
    assert ds.status_code == 202
    # a dataset job is not a sweep, and a queued/running dataset is not yet usable (409)
    assert api.get(f"/sweeps/{ds.json()['job_id']}").status_code == 404
    r = api.post("/sweeps", json={"dataset_id": ds.json()["id"]})
    if r.status_code != 202:  # it may already have finished on a fast machine
        _problem(r, 409, "body.dataset_id")
    else:
        api.post(f"/jobs/{r.json()['id']}/cancel")
    assert api.get("/sweeps", params={"limit": 0}).status_code == 422
    with httpx.Client(base_url=str(api.base_url)) as anon:
        assert anon.get("/sweeps").status_code == 401


@pytest.mark.slow
def test_reproduce_fanout_on_ray_gives_what_a_local_reproduce_gives(ray_address: str, tmp_path: Path) -> None:
    """Two combinations as Ray tasks; the second one's numbers equal a reproduce of it run here."""
    from app.jobs.ray_executor import ray_map
    from core.experiments.fanout import Combination, fanout_reproduce, run_combination

    opts: dict[str, Any] = {"figures": False, "experiments": ("rig_surrogate", "rig_combined")}

    def on_ray(fn: Any, xs: list[Any]) -> list[Any]:
        return ray_map(fn, xs, kind="experiment_batch")

    agg = fanout_reproduce("smoke", tmp_path / "ray", [0], [None, 3], map_items=on_ray, engine="ray", **opts)
    assert agg["n"] == 2 and (tmp_path / "ray" / "seed-0_instance-3" / "results.json").is_file()
    local = run_combination(Combination(0, 3), preset="smoke", out=tmp_path / "local", **opts)
    assert agg["combinations"][1]["experiments"] == local["experiments"]
    vals = [c["experiments"]["rig_combined"]["itae"] for c in agg["combinations"]]
    assert math.isclose(agg["experiments"]["rig_combined"]["itae"]["mean"], sum(vals) / 2)
