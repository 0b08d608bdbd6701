"""One experiment spec from every origin: the CLI and the REST API record the same ``params`` for the same
settings, and every bad value a worker used to meet later is a 422 naming the field before anything exists."""

from __future__ import annotations

import json
from typing import Any

import httpx
import pytest
from typer.testing import CliRunner

from app.cli.main import cli
from tests.service.conftest import Server, wait_job

#: A tiny experiment: the analytical plant and model, 8 members, 0.2 s.
SETTINGS: dict[str, Any] = {
    "plant": {"plant": "analytical"},
    "model": {"kind": "analytical"},
    "planner": {"planner": "nempc", "population": 8, "control_dt": 0.02, "seed": 3},
    "reference": {"kind": "steps", "targets": [[0.2, -0.1]], "hold_s": 0.2},
    "seed": 5,
}


def _records(api: httpx.Client) -> set[int]:
    return {r["id"] for r in api.get("/experiments", params={"limit": 200}).json()["items"]}


def test_an_experiment_from_the_cli_and_one_over_rest_record_identical_params(
    api: httpx.Client, server: Server, tmp_path: Any
) -> None:
    before = _records(api)
    spec_file = tmp_path / "spec.json"
    spec_file.write_text(json.dumps(SETTINGS))
    result = CliRunner().invoke(
        cli, ["experiment", "--spec", str(spec_file), "--data-dir", str(server.data_dir)]
    )
    assert result.exit_code == 0, result.output
    (cli_id,) = _records(api) - before

    r = api.post("/experiments", json={"name": "from rest", **SETTINGS})
    assert r.status_code == 202, r.text
    rest = r.json()
    wait_job(api, rest["job_id"], timeout=300)

    from_cli = api.get(f"/experiments/{cli_id}").json()
    from_rest = api.get(f"/experiments/{rest['id']}").json()
    assert from_cli["params"] == from_rest["params"]
    assert from_rest["params"]["planner"]["population"] == 8 and from_rest["params"]["seed"] == 5
    assert from_cli["plant"] == from_rest["plant"] == "analytical"
    assert from_cli["origin"] == "cli" and from_rest["origin"] == "api"
    assert from_rest["status"] == "succeeded", from_rest["error"]


def test_earlier_bodies_map_onto_the_same_spec(api: httpx.Client) -> None:
    """``plant: "rig"`` + ``rig`` + ``model_id`` + ``nempc`` (the earlier shape) is read as the spec."""
    body = {"plant": "rig", "rig": {"instance_seed": 4}, "nempc": {"population": 8}, "seed": 1,
            "reference": {"kind": "steps", "targets": [[0.1, 0.1]], "hold_s": 0.2}}  # fmt: skip
    r = api.post("/experiments", json=body)
    assert r.status_code == 202, r.text
    params = r.json()["params"]
    assert params["plant"]["plant"] == "rig" and params["plant"]["instance_seed"] == 4
    assert params["planner"] == {**params["planner"], "planner": "nempc", "population": 8}
    assert params["model"] == {"kind": "analytical", "dt_sim": 0.001, "params": params["model"]["params"]}
    api.post(f"/jobs/{r.json()['job_id']}/cancel")


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"plant": {"plant": "rig", "overrides": {"teapot": 1}}}, "body.plant"),
        ({"plant": {"plant": "rig", "stiffness_scale": -5}}, "body.plant"),
        ({"plant": "rig", "rig": {"stiffness_scale": -5}}, "body"),
        ({"plant": {"plant": "analytical", "params": {"m": -1.0}}}, "body.plant"),
        ('{"planner": {"population": 16, "q": [0, 0, 0, 0, 0.1, 0.1, 1e999, 50]}}', "body.planner"),
        ('{"plant": {"plant": "rig", "stiffness_scale": 1e999}}', "body.plant"),
        ({"model": {"kind": "record", "id": 999_999}}, "body.model.id"),
        ({"model_id": 999_999}, "body.model.id"),
        ({"model": {"kind": "bundle", "path": "/etc"}}, "body"),
        ({"plant": {"plant": "learned", "model": {"kind": "bundle", "path": "/etc"}}}, "body"),
        ({"plant": {"plant": "hardware", "registry_dir": "/tmp/elsewhere"}}, "body.plant"),
        ({"reference": {"kind": "random_steps", "n": 1000, "hold_s": 3600}}, "body.reference"),
        ({"planner": {"planner": "teapot"}}, "body.planner"),
        (
            {"planner": {"dt": 0.05, "control_dt": 0.05}},
            "body.planner.dt",
        ),  # the analytical model steps 0.02 s
    ],
)
def test_a_bad_spec_is_a_422_naming_the_field_and_creates_nothing(
    api: httpx.Client, server: Server, body: dict[str, Any] | str, field: str
) -> None:
    before = _records(api)
    n_jobs = server.db().execute("SELECT count(*) FROM jobs").fetchone()[0]
    text = body if isinstance(body, str) else json.dumps(body)  # 1e999 is JSON text for a float out of range
    r = api.post("/experiments", content=text, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    problem = r.json()
    where = json.dumps(problem)
    assert field in where, problem
    assert _records(api) == before
    assert server.db().execute("SELECT count(*) FROM jobs").fetchone()[0] == n_jobs
