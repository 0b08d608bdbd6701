"""The REST API against a real service: records, the dataset job end to end, bad inputs, traversal, tokens."""

from __future__ import annotations

import io
import json
import math
import tarfile
from pathlib import Path

import httpx
import numpy as np
import pyarrow.parquet as pq
import pytest

from app.db.recording import record
from tests.service.conftest import TOKEN, Server, wait_job


def _problem(r: httpx.Response, status: int | tuple[int, ...], field: str | None = None) -> dict:
    statuses = (status,) if isinstance(status, int) else status
    assert r.status_code in statuses, (r.status_code, r.text)
    assert r.headers["content-type"].startswith("application/problem+json"), r.headers
    body = r.json()
    assert body["status"] == r.status_code and body["title"]
    if field is not None:
        assert field in body["detail"], body
    return body


@pytest.fixture(scope="module")
def dataset(server: Server) -> dict:
    """A small analytical dataset made through the API (the real dataset job)."""
    with server.client() as c:
        body = {
            "plant": "analytical",
            "runs": 2,
            "duration_s": 1.0,
            "seed": 7,
            "tags": ["smoke"],
            "name": "tiny",
        }
        r = c.post("/datasets", json=body)
        assert r.status_code == 202, r.text
        rec = r.json()
        assert r.headers["location"] == f"/api/v1/datasets/{rec['id']}"
        assert rec["status"] == "queued" and rec["job_id"] and rec["seed"] == 7
        job = wait_job(c, rec["job_id"], timeout=120)
        assert job["status"] == "succeeded", (job, c.get(f"/jobs/{job['id']}/log").text[-2000:])
        return c.get(f"/datasets/{rec['id']}").json()


def test_dataset_job_records_metrics_and_artifacts(server: Server, api: httpx.Client, dataset: dict) -> None:
    assert dataset["status"] == "succeeded" and dataset["runs"] == 2 and dataset["plant"] == "analytical"
    assert dataset["metrics"]["runs"] == 2 and dataset["metrics"]["samples"] == 2 * 1001
    assert dataset["content_hash"] and dataset["software_version"] and dataset["code_revision"]
    assert dataset["artifact_dir"] == f"artifacts/datasets/{dataset['id']}"
    plant = dataset["params"].pop("plant")  # the validated plant spec, in full
    assert plant["plant"] == "analytical" and plant["params"]["m"] > 0
    assert dataset["params"] == {"runs": 2, "duration_s": 1.0, "seed": 7, "preset": None, "signal": None}
    files = {f["name"]: f for f in api.get(f"/datasets/{dataset['id']}/artifacts").json()}
    assert {"metadata.json", "runs/run_000.parquet", "runs/run_001.parquet"} <= set(files)
    meta = api.get(files["metadata.json"]["url"].removeprefix("/api/v1")).json()
    assert meta["hash"] == dataset["content_hash"] and meta["seed"] == 7
    raw = api.get(f"/datasets/{dataset['id']}/artifacts/runs/run_001.parquet").content
    table = pq.read_table(io.BytesIO(raw))
    assert table.num_rows == 1001 and "p1" in table.column_names
    tgz = api.get(f"/datasets/{dataset['id']}/archive")
    assert tgz.headers["content-type"] == "application/gzip"
    with tarfile.open(fileobj=io.BytesIO(tgz.content), mode="r:gz") as tar:
        names = tar.getnames()
        assert f"dataset-{dataset['id']}/metadata.json" in names
        member = tar.extractfile(f"dataset-{dataset['id']}/runs/run_001.parquet")
        assert member is not None and member.read() == raw
    series = api.get(f"/datasets/{dataset['id']}/metrics").json()["series"]
    assert series[0]["name"] == "run_duration_s" and series[0]["value"] == pytest.approx([1.0, 1.0])


def test_cli_records_listed_filtered_sorted_paginated_patched_deleted(server: Server, api: httpx.Client,
                                                                      dataset: dict) -> None:  # fmt: skip
    """Records the CLI makes (app.db.recording, into the running service's database) are API records."""
    ids = []
    for i in range(3):
        with record("dataset", params={"plant": "rig", "i": i}, seed=i, data_dir=server.data_dir,
                    tags=["batch", f"n{i}"]) as rec:  # fmt: skip
            (rec.artifact_dir / "metadata.json").write_text(json.dumps({"i": i}))
            rec.set(plant="rig", runs=1, duration_s=0.5)
            rec.set_metrics({"score": float("nan"), "nested": {"inf": float("inf"), "ok": 1.5}})
        ids.append(rec.id)
    one = api.get(f"/datasets/{ids[0]}").json()
    assert (one["origin"], one["status"], one["plant"], one["job_id"]) == ("cli", "succeeded", "rig", None)
    reasons = one["metrics"].pop("null_reasons")  # a non-finite metric is null, and says why
    assert one["metrics"] == {"score": None, "nested": {"inf": None, "ok": 1.5}}
    assert sorted(reasons) == ["nested.inf", "score"]
    page = api.get("/datasets", params={"tag": "batch", "sort": "id", "limit": 2}).json()
    assert page["total"] == 3 and [d["id"] for d in page["items"]] == ids[:2]
    page2 = api.get("/datasets", params={"tag": "batch", "sort": "id", "limit": 2, "offset": 2}).json()
    assert [d["id"] for d in page2["items"]] == ids[2:]
    desc = api.get("/datasets", params={"tag": "batch", "sort": "-id"}).json()
    assert [d["id"] for d in desc["items"]] == ids[::-1]
    assert api.get("/datasets", params={"tag": "n1"}).json()["total"] == 1
    assert api.get("/datasets", params={"status": "failed", "tag": "batch"}).json()["total"] == 0
    assert dataset["id"] in [d["id"] for d in api.get("/datasets", params={"tag": "smoke"}).json()["items"]]

    r = api.patch(f"/datasets/{ids[0]}", json={"tags": ["kept", "kept"], "notes": "looked fine"})
    assert r.status_code == 200 and r.json()["tags"] == ["kept"] and r.json()["notes"] == "looked fine"
    _problem(api.patch(f"/datasets/{ids[0]}", json={"params": {"runs": 5}}), 422, "params")
    assert api.get(f"/datasets/{ids[0]}").json()["params"] == {"plant": "rig", "i": 0}

    assert api.get(f"/datasets/{ids[1]}/artifacts").json()[0]["name"] == "metadata.json"
    assert api.delete(f"/datasets/{ids[1]}").status_code == 204
    _problem(api.get(f"/datasets/{ids[1]}"), 404)
    _problem(api.get(f"/datasets/{ids[1]}/artifacts/metadata.json"), 404)
    assert not (server.data_dir / "artifacts" / "datasets" / str(ids[1])).exists()


def test_delete_refused_while_running(api: httpx.Client) -> None:
    r = api.post("/datasets", json={"plant": "analytical", "runs": 4, "duration_s": 30.0, "seed": 1})
    rec = r.json()
    _problem(api.delete(f"/datasets/{rec['id']}"), 409, "cancel")
    api.post(f"/jobs/{rec['job_id']}/cancel")
    assert wait_job(api, rec["job_id"], timeout=60)["status"] == "cancelled"
    assert api.get(f"/datasets/{rec['id']}").json()["status"] == "cancelled"
    assert api.delete(f"/datasets/{rec['id']}").status_code == 204


HUGE = list(range(50_000))  # ≈ 340 kB: under the body limit, over every list bound


@pytest.mark.parametrize(
    ("path", "body", "field"),
    [
        ("/datasets", {"plant": "analytical", "runs": "two", "duration_s": 1}, "runs"),
        ("/datasets", {"plant": "analytical", "runs": 2.5, "duration_s": 1}, "runs"),
        ("/datasets", {"plant": "moon", "runs": 2, "duration_s": 1}, "plant"),
        ("/datasets", {"plant": "rig", "runs": 0, "duration_s": 1}, "runs"),
        ("/datasets", {"plant": "rig", "runs": 10**12, "duration_s": 1}, "runs"),
        ("/datasets", {"plant": "rig", "runs": 2, "duration_s": -1}, "duration_s"),
        ("/datasets", {"plant": "rig", "runs": 2, "duration_s": 1e300}, "duration_s"),
        ("/datasets", {"plant": "rig", "runs": 2, "duration_s": 1, "seed": -3}, "seed"),
        ("/datasets", {"plant": "rig", "runs": 2, "duration_s": 1, "colour": "red"}, "colour"),
        ("/datasets", {"plant": "rig", "duration_s": 1}, "runs"),
        (
            "/datasets",
            {"plant": "analytical", "runs": 2, "duration_s": 1, "signal": {"kind": "nope"}},
            "signal",
        ),
        ("/datasets", {"plant": "analytical", "runs": 2, "duration_s": 1, "tags": HUGE}, "tags"),
        ("/datasets", [1, 2, 3], "body"),
        ("/models", {"kind": "error", "dataset_id": 1}, "base_model_id"),
        ("/models", {"kind": "hybrid", "dataset_id": 1, "base_model_id": 1}, "base_model_id"),
        ("/datasets", {"plant": "rig", "runs": 1, "duration_s": 1, "rig": {"bogus": 1}}, "plant.bogus"),
        ("/datasets", {"plant": "analytical", "runs": 1, "duration_s": 1, "rig": {}}, "rig"),
        ("/models", {"kind": "surrogate", "dataset_id": 10**6}, "dataset_id"),
        ("/models", {"kind": "surrogate", "dataset_id": 1, "overrides": {"lr": -1}}, "overrides.lr"),
        ("/experiments", {"nempc": {"population": 10**9}}, "population"),
        ("/experiments", {"nempc": {"horizon": 0}}, "horizon"),
        ("/experiments", {"reference": {"kind": "steps", "targets": [[9, 9]]}}, "targets"),
        ("/experiments", {"nempc": {"q": HUGE}}, "q"),
        ("/pipelines", {"preset": "enormous"}, "preset"),
        ("/pipelines", {"preset": "smoke", "precision": "float16"}, "precision"),
        ("/jobs", {"kind": "sleep", "seconds": 10**6}, "seconds"),
    ],
)
def test_bad_bodies_get_422_problem_naming_the_field(
    api: httpx.Client, path: str, body: object, field: str
) -> None:
    r = api.post(path, content=json.dumps(body), headers={"content-type": "application/json"})
    _problem(r, 422, field)


@pytest.mark.parametrize("raw", ['{"plant": "rig", "runs": NaN, "duration_s": 1}',
                                 '{"plant": "rig", "runs": 2, "duration_s": Infinity}',
                                 '{"plant": "rig", "runs": 2, "duration_s": -Infinity}',
                                 '{"plant": "rig", "runs": 2,', "not json"])  # fmt: skip
def test_non_finite_and_malformed_json_refused(api: httpx.Client, raw: str) -> None:
    _problem(api.post("/datasets", content=raw, headers={"content-type": "application/json"}), 422, "body")


def test_huge_body_is_413(api: httpx.Client) -> None:
    big = json.dumps({"plant": "rig", "runs": 2, "duration_s": 1, "notes": "x" * 2_000_000})
    _problem(api.post("/datasets", content=big, headers={"content-type": "application/json"}), 413)


def test_records_sort_by_a_metric_over_all_pages_and_jobs_sort(server: Server, api: httpx.Client) -> None:
    """``sort=metrics.<name>`` orders the whole result set in SQL (not one page); records without it come last."""
    itaes = [3.0, None, 1.0, 2.5, 0.5]
    ids = []
    for i, itae in enumerate(itaes):
        with record("experiment", params={"plant": "rig", "i": i}, seed=i, data_dir=server.data_dir,
                    tags=["metric-sort"]) as rec:  # fmt: skip
            rec.set_metrics({"itae": itae} if itae is not None else {"mean_error": 0.1})
        ids.append(rec.id)
    by = dict(zip(ids, itaes, strict=True))
    seen = []
    for offset in (0, 2, 4):
        page = api.get("/experiments", params={"tag": "metric-sort", "sort": "metrics.itae", "limit": 2,
                                              "offset": offset}).json()  # fmt: skip
        seen += [e["id"] for e in page["items"]]
    assert [by[i] for i in seen] == [0.5, 1.0, 2.5, 3.0, None]
    desc = api.get("/experiments", params={"tag": "metric-sort", "sort": "-metrics.itae"}).json()["items"]
    assert [by[e["id"]] for e in desc] == [3.0, 2.5, 1.0, 0.5, None]
    for bad in ("metrics.", "metrics.a-b", "metrics.x;drop", "-metrics"):
        _problem(api.get("/experiments", params={"sort": bad}), 422, "sort")

    asc = api.get("/jobs", params={"sort": "id", "limit": 500}).json()["items"]
    assert [j["id"] for j in asc] == sorted(j["id"] for j in asc)
    kinds = [j["kind"] for j in api.get("/jobs", params={"sort": "kind", "limit": 500}).json()["items"]]
    assert kinds == sorted(kinds)
    _problem(api.get("/jobs", params={"sort": "password"}), 422, "sort")


@pytest.mark.parametrize(
    ("query", "field"),
    [({"limit": 0}, "limit"), ({"limit": 10**9}, "limit"), ({"status": "weird"}, "status"),
     ({"sort": "password"}, "sort"), ({"offset": -1}, "offset"), ({"tag": "a b"}, "tag")],
)  # fmt: skip
def test_bad_queries(api: httpx.Client, query: dict, field: str) -> None:
    _problem(api.get("/datasets", params=query), 422, field)


def test_unknown_ids_are_404_problem(api: httpx.Client) -> None:
    _problem(api.get("/datasets/999999"), 404)
    _problem(api.get("/jobs/999999/events"), 404)
    _problem(api.post("/jobs/999999/cancel"), 404)
    _problem(api.get("/datasets/99999999999999999999999"), 422)
    _problem(api.get("/compare", params={"experiments": "1,x"}), 422, "experiments")


@pytest.mark.parametrize(
    "name",
    ["..%2F..%2Fsoftmpc.db", "%2E%2E/%2E%2E/softmpc.db", "../../softmpc.db", "runs/../../../softmpc.db",
     "%2Fetc%2Fpasswd", "/etc/passwd", "..%5C..%5Csoftmpc.db", "runs%5C..%5C..%5Csoftmpc.db",
     "runs/%2E%2E/metadata.json", "runs//run_000.parquet", "%00metadata.json", "metadata.json%00"],
)  # fmt: skip
def test_path_traversal_refused(server: Server, dataset: dict, name: str) -> None:
    # Raw URL (httpx would normalise dot segments): the server must refuse whatever reaches it.
    url = f"{server.url}/api/v1/datasets/{dataset['id']}/artifacts/{name}"
    r = httpx.get(httpx.URL(url), timeout=10, headers=server.headers)
    assert r.status_code in (400, 404, 422), (name, r.status_code)
    assert b"SQLite format" not in r.content and b"root:" not in r.content


def test_artifact_symlink_out_of_data_dir_is_not_served(
    server: Server, api: httpx.Client, dataset: dict
) -> None:
    root = server.data_dir / "artifacts" / "datasets" / str(dataset["id"])
    link = root / "escape.db"
    link.symlink_to(server.data_dir / "softmpc.db")
    try:
        assert "escape.db" not in {f["name"] for f in api.get(f"/datasets/{dataset['id']}/artifacts").json()}
        _problem(api.get(f"/datasets/{dataset['id']}/artifacts/escape.db"), 404)
    finally:
        link.unlink()


def test_token_enforced_when_configured(server: Server) -> None:
    with httpx.Client(base_url=f"{server.url}/api/v1", timeout=10) as c:
        _problem(c.get("/datasets"), 401)
        _problem(c.get("/datasets", headers={"Authorization": "Bearer wrong"}), 401)
        _problem(c.get("/datasets", headers={"Authorization": f"Basic {TOKEN}"}), 401)
        _problem(c.post("/jobs", json={"kind": "sleep"}), 401)
        _problem(c.get("/jobs/1/events"), 401)
        assert c.get("/datasets", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
        assert c.get("/datasets", cookies={"softmpc_token": TOKEN}).status_code == 200
        _problem(c.get("/datasets", cookies={"softmpc_token": TOKEN[:-1] + "X"}), 401)
    assert httpx.get(f"{server.url}/healthz").status_code == 200  # probes stay open
    assert httpx.get(f"{server.url}/readyz").status_code == 200


def test_token_required_beyond_loopback(tmp_path: Path) -> None:
    from pydantic import ValidationError

    from app.settings import Settings

    with pytest.raises(ValidationError, match="SOFTMPC_API_TOKEN is required"):
        Settings(host="0.0.0.0", data_dir=tmp_path)
    assert Settings(host="0.0.0.0", api_token="x" * 16, data_dir=tmp_path).api_token == "x" * 16


def test_readyz_reports_each_check(server: Server) -> None:
    r = httpx.get(f"{server.url}/readyz")
    assert r.status_code == 200
    assert {k: r.json()["checks"][k] for k in ("database", "schema", "supervisor")} == {
        "database": "ok", "schema": "ok", "supervisor": "ok",
    }  # fmt: skip


def test_openapi_and_docs(server: Server) -> None:
    spec = httpx.get(f"{server.url}/openapi.json").json()
    for path in ("/api/v1/datasets", "/api/v1/jobs/{job_id}/events", "/api/v1/compare"):
        assert path in spec["paths"]
    err = spec["paths"]["/api/v1/datasets"]["post"]["responses"]["422"]["content"]
    assert "application/problem+json" in err
    assert httpx.get(f"{server.url}/docs").status_code == 200
    assert not math.isnan(0.0)


def test_simulate_matches_the_cli(api: httpx.Client) -> None:
    from typer.testing import CliRunner

    from app.cli.main import cli

    args = {
        "plant": "analytical",
        "u": [200, 8, 8, 120],
        "dt": 0.02,
        "steps": 15,
        "x0": [8, 8, 8, 8, 0, 0, 0.1, 0],
    }
    r = api.post("/simulate", json=args)
    assert r.status_code == 200, r.text
    result = CliRunner().invoke(
        cli, ["simulate", "--plant", "analytical", "--u", "[200, 8, 8, 120]", "--dt", "0.02", "--steps", "15",
              "--x0", json.dumps(args["x0"])],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    expected = json.loads(result.stdout)
    got = r.json()
    assert got["t"] == expected["t"] and got["state_names"] == expected["state_names"]
    np.testing.assert_allclose(got["x"], expected["x"], rtol=1e-12, atol=1e-12)
    assert got["x"][-1][6] > 0.1  # chamber 1 pressurised: the joint bends


@pytest.mark.parametrize(
    ("body", "field"),
    [({"plant": "analytical", "u": [500, 8, 8, 8], "dt": 0.02, "steps": 2}, "u"),
     ({"plant": "analytical", "u": [8, 8, 8], "dt": 0.02, "steps": 2}, "u"),
     ({"plant": "analytical", "u": [[8, 8, 8, 8]], "dt": 0.02, "steps": 2}, "u"),
     ({"plant": "analytical", "u": [8, 8, 8, 8], "dt": 5, "steps": 1000}, "steps"),
     ({"plant": "analytical", "u": [8, 8, 8, 8], "dt": 0.02, "steps": 2, "params": {"m": "heavy"}}, "params"),
     ({"plant": "learned", "u": [8, 8, 8, 8], "dt": 0.02, "steps": 2}, "model_id"),
     ({"plant": "analytical", "u": [8, 8, 8, 8], "dt": 0.02, "steps": 2, "x0": [8] * 6 + [4, 0]}, "x0")],
)  # fmt: skip
def test_simulate_bad_inputs(api: httpx.Client, body: dict, field: str) -> None:
    _problem(api.post("/simulate", json=body), 422, field)


def test_model_then_experiment_then_compare(api: httpx.Client, dataset: dict) -> None:
    """The real kinds end to end on a tiny scale: train N_sim (smoke), run NEMPC with it on the rig."""
    r = api.post(
        "/models", json={"kind": "surrogate", "dataset_id": dataset["id"], "preset": "smoke", "seed": 2}
    )
    assert r.status_code == 202, r.text
    model = r.json()
    job = wait_job(api, model["job_id"], timeout=240)
    assert job["status"] == "succeeded", api.get(f"/jobs/{job['id']}/log").text[-3000:]
    model = api.get(f"/models/{model['id']}").json()
    assert model["kind"] == "surrogate" and model["dataset_id"] == dataset["id"]
    assert model["metrics"]["n_params"] > 0
    series = {s["name"]: s for s in api.get(f"/models/{model['id']}/metrics").json()["series"]}
    assert "val_loss" in series and len(series["val_loss"]["step"]) >= 2
    names = {f["name"] for f in api.get(f"/models/{model['id']}/artifacts").json()}
    assert "metadata.json" in names
    # section 2.5's figures on the held-out runs, with the analytical model beside the network
    assert {"evaluation/horizon_validation.png", "evaluation/trajectory_validation.png"} <= names
    evals = {k: v for k, v in model["metrics"].items() if k.startswith("eval.")}
    assert any(k.startswith("eval.N_sim.") for k in evals) and any(
        k.startswith("eval.analytical.") for k in evals
    )

    body = {"plant": "rig", "model_id": model["id"], "nempc": {"population": 32, "horizon": 3},
            "reference": {"kind": "steps", "targets": [[0.3, -0.2]], "hold_s": 0.3}, "name": "tiny"}  # fmt: skip
    r = api.post("/experiments", json=body)
    assert r.status_code == 202, r.text
    exp = r.json()
    job = wait_job(api, exp["job_id"], timeout=240)
    assert job["status"] == "succeeded", api.get(f"/jobs/{job['id']}/log").text[-3000:]
    exp = api.get(f"/experiments/{exp['id']}").json()
    assert exp["model_id"] == model["id"] and exp["metrics"]["n_steps"] == 30
    as_json = api.get(f"/experiments/{exp['id']}/timeseries").json()
    assert len(as_json["t"]) == 30 and as_json["ref_u"][0] == pytest.approx(0.3)
    csv = api.get(f"/experiments/{exp['id']}/timeseries", params={"format": "csv"})
    assert csv.headers["content-type"].startswith("text/csv") and len(csv.text.strip().splitlines()) == 31
    parquet = pq.read_table(
        io.BytesIO(api.get(f"/experiments/{exp['id']}/timeseries?format=parquet").content)
    )
    assert parquet.num_rows == 30
    errors = api.get(f"/experiments/{exp['id']}/metrics").json()["series"]
    assert errors[0]["name"] == "tracking_error" and len(errors[0]["step"]) == 30
    table = api.get("/compare", params={"experiments": f"{exp['id']}"}).json()
    row = table["rows"][0]
    assert row["model"].startswith("N_sim") and row["mean_error"] == pytest.approx(
        exp["metrics"]["mean_error"]
    )
    assert row["execution_time_s"] == pytest.approx(exp["metrics"]["step_time_ms_median"] / 1e3)
    _problem(api.get("/compare", params={"experiments": "999999"}), 404)
    # N_err needs a surrogate underneath, and only succeeded records can be used.
    r = api.post("/models", json={"kind": "error", "dataset_id": dataset["id"], "base_model_id": model["id"]})
    assert r.status_code == 202
    err_model = r.json()
    bad = {"kind": "error", "dataset_id": dataset["id"], "base_model_id": err_model["id"]}
    _problem(api.post("/models", json=bad), 422, "base_model_id")
    api.post(f"/jobs/{err_model['job_id']}/cancel")
    assert wait_job(api, err_model["job_id"], timeout=60)["status"] == "cancelled"
