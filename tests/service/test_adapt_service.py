"""Online refit of N_err in an experiment the service runs (issue 17): ``POST /experiments`` with ``adapt`` on a
drifting rig, through the real service (uvicorn, spawned workers, SQLite), and the pipeline's ``adapt`` option.

The combined model is trained by the service itself (smoke preset on small datasets); the run drifts hard (the
bellows twice as stiff and a payload from 0.5 s) and the gate is loose (no margin, a wide original bound), so the
refit candidates, trained on the drifted rig's steps, beat the pre-drift model and are accepted: seeded, so the
same every time on one machine."""

from __future__ import annotations

import json
import sqlite3
from typing import Any

import httpx
import pytest

from tests.service.conftest import Server, wait_for, wait_job

#: A loaded 2-core machine: datasets and smoke trainings take seconds each, the run below about a minute.
JOB_S = 600.0
DRIFT = {"stiffness": {"start_s": 0.5, "duration_s": 0.0, "scale": 2.0},
         "payload": {"start_s": 0.5, "duration_s": 0.0, "mass_kg": 0.5}}  # fmt: skip
#: Requests at 6, 9 and 12 s of plant time, each answered 1 s later; short trainings on the recent data alone; a
#: loose gate (no margin, a wide original bound, no recheck).
ADAPT = {"window_s": 10.0, "holdout_s": 2.5, "min_data_s": 6.0, "every_s": 3.0, "latency_s": 1.0,
         "replay_ratio": 0.0, "stages": [{"horizon": 5, "epochs": 6}], "windows_per_epoch": 256,
         "batch_size": 64, "lr": 2e-3, "patience": 6, "margin": 0.0, "original_bound": 100.0, "seed": 1, "step_size": 1.0,
         "recheck_bound": None}  # fmt: skip
PLANNER = {"planner": "nempc", "population": 48, "horizon": 5, "control_dt": 0.02, "seed": 2}
#: A sine keeps exciting the robot: the recent window and its held-out end see the same kind of motion.
REFERENCE = {"kind": "sine", "amplitude": [0.5, 0.5], "frequency_hz": [0.4, 0.6], "duration": 14.0}


def _done(api: httpx.Client, body: dict[str, Any]) -> dict[str, Any]:
    job = wait_job(api, body["job_id"], timeout=JOB_S)
    assert job["status"] == "succeeded", job
    return job


def _post(api: httpx.Client, path: str, body: dict[str, Any]) -> dict[str, Any]:
    r = api.post(path, json=body)
    assert r.status_code == 202, r.text
    return dict(r.json())


@pytest.fixture(scope="module")
def models(server: Server) -> dict[str, int]:
    """A surrogate and a combined model record, trained by the service (smoke preset, small datasets)."""
    with server.client() as api:
        ana = _post(
            api, "/datasets", {"plant": {"plant": "analytical"}, "runs": 3, "duration_s": 8.0, "seed": 0}
        )
        rig = _post(api, "/datasets", {"plant": {"plant": "rig"}, "runs": 3, "duration_s": 8.0, "seed": 1})
        _done(api, ana)
        _done(api, rig)
        sur = _post(api, "/models", {"kind": "surrogate", "dataset_id": ana["id"], "preset": "smoke"})
        _done(api, sur)
        comb = _post(api, "/models", {"kind": "combined", "dataset_id": rig["id"], "base_model_id": sur["id"],
                                      "preset": "smoke"})  # fmt: skip
        _done(api, comb)
    return {"surrogate": sur["id"], "combined": comb["id"], "rig_dataset": rig["id"]}


def _experiment(model_id: int, **extra: Any) -> dict[str, Any]:
    return {"name": "adapting", "plant": {"plant": "rig", "drift": DRIFT},
            "model": {"kind": "record", "id": model_id}, "planner": PLANNER, "reference": REFERENCE,
            "seed": 4, **extra}  # fmt: skip


def test_an_experiment_with_adapt_refits_in_a_worker_swaps_and_records_the_accepted_models(
    server: Server, api: httpx.Client, models: dict[str, int]
) -> None:
    body = _post(api, "/experiments", _experiment(models["combined"], adapt=ADAPT))
    assert body["params"]["adapt"]["every_s"] == 3.0 and body["params"]["plant"]["drift"]["stiffness"]
    _done(api, body)
    rec = api.get(f"/experiments/{body['id']}").json()
    ad = rec["metrics"]["adaptation"]
    assert ad["model_id"] == models["combined"] and ad["candidates"] == 3, ad
    assert [d["t_request"] for d in ad["decisions"]] == pytest.approx([6.0, 9.0, 12.0], abs=0.021)
    assert ad["accepted"] >= 1, [d["reason"] for d in ad["decisions"]]
    assert ad["accepted"] == sum(d["accepted"] for d in ad["decisions"]) == len(ad["model_ids"])
    assert "unrecorded" not in ad

    # every gate decision and every swap is an event of the run, the refits answered by another process
    result = json.loads(api.get(f"/experiments/{body['id']}/artifacts/result.json").content)
    events = result["meta"]["events"]
    refits = [e for e in events if e["kind"] == "refit"]
    swaps = [e for e in events if e["kind"] == "model"]
    assert [e["candidate"] for e in refits] == [1, 2, 3]
    with server.db() as con:
        job_pid = con.execute("SELECT pid FROM jobs WHERE id = ?", (body["job_id"],)).fetchone()[0]
    assert job_pid and all(e["pid"] not in (job_pid, 0) for e in refits)
    assert len(swaps) == len(ad["swaps"]) >= 1 and all(e["source"] == "refit" for e in swaps)
    assert [s["step"] for s in ad["swaps"]] == [e["step"] for e in swaps]
    assert [s["candidate"] for s in ad["swaps"]] == [
        d["candidate"] for d in ad["decisions"] if d["accepted"]
    ][: len(swaps)]
    # the time series says which model version each step ran with: the swaps' rows
    ts = api.get(f"/experiments/{body['id']}/timeseries").json()
    mv = ts["model_version"]
    for s in ad["swaps"]:
        assert mv[s["step"]] == s["model_version"] and mv[s["step"] - 1] == s["model_version"] - 1
        assert ts["t"][s["step"]] == pytest.approx(s["t"], abs=1e-6)

    # the accepted candidates are model records: combined, a chain of parents from the run's model, the gate's
    # figures as metrics, a loadable bundle, the base and the replayed data of the first model
    parent = models["combined"]
    for n, mid in enumerate(ad["model_ids"]):
        m = api.get(f"/models/{mid}").json()
        assert m["kind"] == "combined" and m["status"] == "succeeded"
        assert m["params"]["parent_model_id"] == parent and m["params"]["experiment_id"] == body["id"]
        assert m["base_model_id"] == models["surrogate"] and m["dataset_id"] == models["rig_dataset"]
        dec = next(d for d in ad["decisions"] if d["candidate"] == m["params"]["candidate"])
        assert dec["accepted"] and m["metrics"]["recent_error"] == pytest.approx(dec["recent_error"])
        assert m["metrics"]["recent_error"] <= m["metrics"]["current_recent_error"]
        names = {a["name"] for a in api.get(f"/models/{mid}/artifacts").json()}
        assert "metadata.json" in names and len(names) >= 2
        if n < len(ad["swaps"]):  # the last accepted one may have come too late to be swapped in
            assert ad["swaps"][n]["model_id"] == mid
        parent = mid
    with server.db() as con:
        con.row_factory = sqlite3.Row
        rows = con.execute("SELECT id, kind, base_model_id, job_id FROM models WHERE json_extract(params, "
                           "'$.experiment_id') = ? ORDER BY id", (body["id"],)).fetchall()  # fmt: skip
    assert [r["id"] for r in rows] == ad["model_ids"] and all(r["job_id"] == body["job_id"] for r in rows)

    # an accepted model is a model like any other: an experiment runs with it
    again = _post(api, "/experiments", {**_experiment(ad["model_ids"][-1]), "duration_s": 1.0})
    _done(api, again)


def test_an_operator_s_hot_swap_during_an_adapting_run_is_followed_and_parents_the_next_candidates(
    api: httpx.Client, models: dict[str, int]
) -> None:
    """An operator swaps another combined model in over ``POST /experiments/{id}/control`` before the first refit
    request (6 s): the adapter takes it up (``metrics.adaptation.followed``), the refits start from it, and the
    first accepted candidate's record names it as its parent; the candidates that follow chain on from there."""
    other = _post(api, "/models", {"kind": "combined", "dataset_id": models["rig_dataset"],
                                   "base_model_id": models["surrogate"], "preset": "smoke", "seed": 5})  # fmt: skip
    _done(api, other)
    body = _post(api, "/experiments", _experiment(models["combined"], adapt=ADAPT))
    exp = body["id"]
    wait_job(api, body["job_id"], {"running"}, timeout=JOB_S)
    wait_for(lambda: (s := api.get(f"/experiments/{exp}/control")).status_code == 200 and s.json().get("planner"),
             timeout=JOB_S, what="the control state")  # fmt: skip
    r = api.post(f"/experiments/{exp}/control", json={"paused": True})
    assert r.status_code == 200, r.text
    r = api.post(f"/experiments/{exp}/control", json={"model_id": other["id"], "paused": False})
    assert r.status_code == 200 and r.json()["requested_model_version"] == 1, r.text
    _done(api, body)

    ad = api.get(f"/experiments/{exp}").json()["metrics"]["adaptation"]
    (followed,) = ad["followed"]
    assert followed["model_id"] == other["id"] and followed["model_version"] == 1
    assert followed["source"] == "api" and followed["t"] < 6.0, followed  # before the first refit request
    result = json.loads(api.get(f"/experiments/{exp}/artifacts/result.json").content)
    events = result["meta"]["events"]
    (op,) = [e for e in events if e["kind"] == "model" and e["source"] == "api"]
    (fe,) = [e for e in events if e["kind"] == "followed"]
    assert fe["step"] >= op["step"] and fe["record_id"] == other["id"]
    # every candidate was refit from the operator's model or a refit of it: none was superseded
    assert ad["candidates"] == 3 and not any(d["reason"].startswith("superseded") for d in ad["decisions"])
    assert ad["accepted"] >= 1, [d["reason"] for d in ad["decisions"]]
    assert [s["model_version"] for s in ad["swaps"]] == list(range(2, 2 + len(ad["swaps"])))
    parent = other["id"]
    for mid in ad["model_ids"]:
        m = api.get(f"/models/{mid}").json()
        assert m["params"]["parent_model_id"] == parent and m["params"]["experiment_id"] == exp
        parent = mid


@pytest.mark.parametrize(
    ("change", "field", "words"),
    [
        ({"model": {"kind": "analytical"}}, "body.adapt", "combined model record"),
        ("surrogate", "body.adapt", "surrogate model"),
        ({"mode": "realtime"}, "body.adapt.latency_s", "real-time"),
        ({"adapt": {**ADAPT, "min_data_s": 2.6}}, "body.adapt.min_data_s", "holdout_s"),
        ({"adapt": {**ADAPT, "window_s": 5.0}}, "body.adapt.min_data_s", "window_s"),
        ({"adapt": {**ADAPT, "margin": 1.5}}, "body.adapt.margin", ""),
    ],
)
def test_adapt_is_refused_with_422_naming_the_field(
    api: httpx.Client, models: dict[str, int], change: Any, field: str, words: str
) -> None:
    body = _experiment(models["combined"], adapt=ADAPT)
    if change == "surrogate":
        body["model"] = {"kind": "record", "id": models["surrogate"]}
    else:
        body.update(change)
    before = api.get("/experiments?limit=1").json()["total"]
    r = api.post("/experiments", json=body)
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    errors = r.json()["errors"]
    assert [e["field"] for e in errors] == [field], errors
    assert words in errors[0]["message"] + r.json()["detail"]
    assert api.get("/experiments?limit=1").json()["total"] == before  # nothing was created


@pytest.mark.parametrize(
    ("adapt", "field"),
    [
        ({"refit": {"margin": 2}}, "body.adapt.refit.margin"),
        (
            {"refit": {"window_s": 8.0}},
            "body.adapt.refit.min_data_s",
        ),  # DEFAULT_REFIT's min_data_s, 10 s, > 8 s
        ({"drift": {"stiffness": {"scale": 99}}}, "body.adapt.drift.stiffness.scale"),
        ({"steps": {"n": 0}}, "body.adapt.steps.n"),
        (False, "body.adapt"),
    ],
)
def test_the_pipeline_s_adapt_option_is_validated(api: httpx.Client, adapt: Any, field: str) -> None:
    r = api.post("/pipelines", json={"preset": "smoke", "adapt": adapt})
    assert r.status_code == 422, r.text
    assert [e["field"] for e in r.json()["errors"]] == [field], r.json()


def test_the_pipeline_s_adapt_option_refuses_a_fan_out_and_a_non_rig_plant(api: httpx.Client) -> None:
    r = api.post("/pipelines", json={"preset": "smoke", "adapt": True, "seeds": [0, 1]})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body.adapt", r.text
    r = api.post("/pipelines", json={"preset": "smoke", "adapt": True,
                                     "plant": {"plant": "learned", "model": {"kind": "paper"}}})  # fmt: skip
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body.adapt", r.text
    r = api.post("/pipelines", json={"preset": "smoke", "adapt": True, "precision": "bfloat16"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body.adapt", r.text
    r = api.post(
        "/pipelines", json={"preset": "smoke", "mode": "realtime", "adapt": {"refit": {"latency_s": 3}}}
    )
    assert r.status_code == 422 and "latency_s" in r.text, r.text  # answers are taken on arrival in real time


def test_a_pipeline_with_adapt_runs_the_adaptation_experiment_with_its_stages_artifacts_and_children(
    api: httpx.Client,
) -> None:
    """Smoke sizes, three 6 s runs on a rig drifting from 0.5 s to 1.5 s (about a minute on a loaded machine)."""
    refit = {
        "window_s": 4.0,
        "holdout_s": 2.5,
        "min_data_s": 3.0,
        "every_s": 1.5,
        "latency_s": 0.5,
        "stages": [{"horizon": 5, "epochs": 2}],
        "windows_per_epoch": 128,
        "margin": 0.0,
        "original_bound": 100.0,
        "recheck_bound": None,  # 6 s runs: no room for the recheck's 2.5 s since a request
    }
    drift = {"stiffness": {"start_s": 0.5, "duration_s": 0.0, "scale": 2.0},
             "payload": {"start_s": 0.5, "duration_s": 0.0, "mass_kg": 0.5}}  # fmt: skip
    body = _post(api, "/pipelines", {"preset": "smoke", "seed": 0, "adapt": {"drift": drift, "refit": refit,
                                                                             "steps": {"n": 3, "hold_s": 2.0}}})  # fmt: skip
    _done(api, body)
    rec = api.get(f"/pipelines/{body['id']}").json()
    m = rec["metrics"]
    assert m["candidates"] >= 1 and m["accepted"] == m["swaps"] <= m["candidates"]
    assert m["accepted"] >= 1, m  # the hard drift and the loose gate: a refit child record below
    assert all(m[f"after_drift.{r}"] > 0 for r in ("frozen", "adaptive", "offline"))
    names = {a["name"] for a in api.get(f"/pipelines/{body['id']}/artifacts").json()}
    assert {"adapt.json", "adapt.md", "stages.json", "timeseries/adapt_adaptive.csv"} <= names
    adapt = json.loads(api.get(f"/pipelines/{body['id']}/artifacts/adapt.json").content)
    assert adapt["drift"]["stiffness"]["scale"] == 2.0 and adapt["candidates"] == m["candidates"]
    # what ran: the fields given over the documented refit (lr, replay, step size left out: DEFAULT_REFIT's)
    from core.experiments.adapt import DEFAULT_REFIT

    assert adapt["refit"]["window_s"] == 4.0 and adapt["refit"]["margin"] == 0.0
    assert {k: adapt["refit"][k] for k in ("lr", "replay_ratio", "step_size")} == {
        "lr": DEFAULT_REFIT.lr,
        "replay_ratio": DEFAULT_REFIT.replay_ratio,
        "step_size": DEFAULT_REFIT.step_size,
    }
    # each swap's paired branch with the swapped-in model repeats the run's own next second (to its end)
    assert len(adapt["swaps"]) == m["swaps"] and all(s["paired_check"] < 1e-6 for s in adapt["swaps"])
    assert m["worst_paired_mean_ratio"] == pytest.approx(max(s["paired_mean_ratio"] for s in adapt["swaps"]))
    assert m["worst_paired_mean_ratio_long"] == pytest.approx(
        max(s["paired_mean_ratio_long"] for s in adapt["swaps"])
    )
    assert all(
        len(s["paired_draws"]["swap"]) == len(s["paired_draws"]["frozen"]) == 4 for s in adapt["swaps"]
    )
    stages = json.loads(api.get(f"/pipelines/{body['id']}/artifacts/stages.json").content)
    assert [s["state"] for s in stages["stages"]] == ["done"] * len(stages["stages"])
    keys = [s["key"] for s in stages["stages"]]
    assert keys[:2] == ["datasets: analytical", "training N_sim"] and "experiment adaptive" in keys
    models = {api.get(f"/models/{i}").json()["name"]: api.get(f"/models/{i}").json()
              for i in rec["children"]["models"]}  # fmt: skip
    assert {"surrogate", "combined", "combined_drifted"} <= set(models)
    assert models["combined_drifted"]["base_model_id"] == models["surrogate"]["id"]
    refits = sorted((v for k, v in models.items() if k.startswith("refit_")), key=lambda v: v["id"])
    assert len(refits) == m["accepted"]
    parent = models["combined"]["id"]  # a chain from the pre-drift model, each on the N_sim and data under it
    for v in refits:
        assert v["kind"] == "combined" and "refit" in v["tags"] and v["params"]["parent_model_id"] == parent
        assert v["base_model_id"] == models["surrogate"]["id"] and v["params"]["candidate"] >= 1
        assert v["metrics"]["recent_error"] <= v["metrics"]["current_recent_error"]  # margin 0: not worse
        parent = v["id"]
    exps = {api.get(f"/experiments/{i}").json()["name"]: api.get(f"/experiments/{i}").json()
            for i in rec["children"]["experiments"]}  # fmt: skip
    assert set(exps) == {"adapt_frozen", "adapt_adaptive", "adapt_offline"}
    assert exps["adapt_offline"]["model_id"] == models["combined_drifted"]["id"]
    assert exps["adapt_adaptive"]["model_id"] == exps["adapt_frozen"]["model_id"] == models["combined"]["id"]
    assert api.get(f"/experiments/{exps['adapt_adaptive']['id']}/timeseries").status_code == 200
