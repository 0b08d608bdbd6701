"""Hardening (issue 16): nothing in a request body can break the service, run unbounded, or store what the
service cannot serve. Every case goes over REST against the real service (tests/service/conftest.py)."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from app.db.recording import finite_point_rows, record
from app.jobs.store import DB_ERROR_TEXT, public_error


def _nested_sum(depth: int) -> dict[str, Any]:
    spec: dict[str, Any] = {"kind": "constant", "value": 100}
    for _ in range(depth):
        spec = {"kind": "sum", "parts": [spec]}
    return spec


def _nested_list(depth: int) -> Any:
    value: Any = 1.0
    for _ in range(depth):
        value = [value]
    return value


def _post(api: httpx.Client, path: str, body: Any) -> httpx.Response:
    # json.dumps of a 900-deep list needs no more than the default recursion limit; send the text as is
    return api.post(path, content=json.dumps(body), headers={"content-type": "application/json"})


def _fields(r: httpx.Response) -> list[str]:
    """The fields a problem names; a rig embedded as the plant spec (``body.plant.…``) also reads as
    ``body.rig.…``, the earlier flat form, so that either body shape is checked the same way."""
    assert r.headers["content-type"].startswith("application/problem+json"), (r.status_code, r.text)
    fields = [e["field"] for e in r.json()["errors"]] or [r.json()["detail"]]
    return fields + [f.replace("body.plant.", "body.rig.", 1) for f in fields if f.startswith("body.plant.")]


def _totals(api: httpx.Client) -> tuple[int, int, int]:
    out = []
    for path in ("/jobs", "/datasets", "/pipelines"):
        r = api.get(path)
        assert r.status_code == 200, (path, r.status_code, r.text[:300])
        out.append(r.json()["total"])
    return out[0], out[1], out[2]


DEEP_BODIES = [
    (
        "/datasets",
        {"plant": "analytical", "runs": 1, "duration_s": 1, "signal": _nested_sum(128)},
        "body.signal",
    ),
    (
        "/datasets",
        {"plant": "analytical", "runs": 1, "duration_s": 1, "signal": _nested_sum(9)},
        "body.signal",
    ),
    (
        "/datasets",
        {
            "plant": "analytical",
            "runs": 1,
            "duration_s": 1,
            "signal": {"kind": "constant", "value": 100, "junk": _nested_list(600)},
        },
        "body.signal",
    ),
    (
        "/datasets",
        {"plant": "rig", "runs": 1, "duration_s": 1, "rig": {"overrides": {"coupling": _nested_list(900)}}},
        "body.rig.overrides.coupling",
    ),
    (
        "/datasets",
        {"plant": "rig", "runs": 1, "duration_s": 1, "rig": {"joint": {"m": _nested_list(300)}}},
        "body.rig.joint.m",
    ),
    ("/pipelines", {"preset": "smoke", "rig": {"overrides": {"gain_scale": _nested_list(500)}}}, "body.rig"),
]


@pytest.mark.parametrize(("path", "body", "field"), DEEP_BODIES)
def test_deeply_nested_bodies_are_refused_before_anything_is_written(
    api: httpx.Client, path: str, body: Any, field: str
) -> None:
    before = _totals(api)
    r = _post(api, path, body)
    assert r.status_code == 422, (r.status_code, r.text[:500])
    assert any(f.startswith(field) for f in _fields(r)), r.json()
    assert _totals(api) == before  # nothing committed, and every list still answers


def test_a_signal_nested_eight_deep_is_still_accepted(api: httpx.Client) -> None:
    r = _post(
        api, "/datasets", {"plant": "analytical", "runs": 1, "duration_s": 0.2, "signal": _nested_sum(7)}
    )
    assert r.status_code == 202, r.text
    assert api.get(f"/jobs/{r.json()['job_id']}").status_code == 200
    assert api.get("/datasets").status_code == 200


# 1e999 parses as inf in JSON: every core config refuses it (allow_inf_nan=False), naming the field.
NON_FINITE = [
    ({"rig": {"stiffness_scale": "@"}}, "body.rig.stiffness_scale"),
    ({"rig": {"rest_offset": ["@", 0.0]}}, "body.rig.rest_offset"),
    ({"rig": {"joint": {"m": "@"}}}, "body.rig.joint.m"),
    ({"rig": {"overrides": {"supply_tau_s": "@"}}}, "body.rig.overrides.supply_tau_s"),
    ({"reference": {"kind": "sine", "amplitude": ["@", 0.1]}}, "body.reference"),
    ({"reference": {"kind": "random_steps", "hold_s": "@"}}, "body.reference"),
]


@pytest.mark.parametrize(("body", "field"), NON_FINITE)
def test_1e999_is_refused_in_every_core_config(api: httpx.Client, body: dict, field: str) -> None:
    raw = json.dumps({"plant": "rig", **body}).replace('"@"', "1e999")
    r = api.post("/experiments", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422, (r.status_code, r.text[:500])
    assert any(f.startswith(field) for f in _fields(r)), r.json()


MEANINGLESS = [
    ("/experiments", {"plant": "rig", "rig": {"stiffness_scale": -5}}, "body.rig.stiffness_scale"),
    ("/experiments", {"plant": "rig", "rig": {"mass_scale": 0}}, "body.rig.mass_scale"),
    (
        "/experiments",
        {"plant": "rig", "rig": {"overrides": {"warp_drive": 1}}},
        "body.rig.overrides.warp_drive",
    ),
    (
        "/experiments",
        {"plant": "rig", "rig": {"overrides": {"gain_scale": [1, 2]}}},
        "body.rig.overrides.gain_scale",
    ),
    (
        "/experiments",
        {"plant": "rig", "rig": {"overrides": {"drop_prob": 3}}},
        "body.rig.overrides.drop_prob",
    ),
    (
        "/experiments",
        {"plant": "rig", "rig": {"overrides": {"delay_ms": 2.5}}},
        "body.rig.overrides.delay_ms",
    ),
    ("/experiments", {"plant": "rig", "rig": {"joint": {"m": -1}}}, "body.rig.joint.m"),
    ("/experiments", {"plant": "rig", "rig": {"joint": {"wings": 2}}}, "body.rig.joint.wings"),
    ("/experiments", {"plant": "rig", "rig": {"instance_seed": 10**30}}, "body.rig.instance_seed"),
    ("/experiments", {"plant": "rig", "rig": {"instance_seed": True}}, "body.rig.instance_seed"),
    ("/pipelines", {"preset": "smoke", "rig": {"instance_seed": -1}}, "body.rig.instance_seed"),
]


@pytest.mark.parametrize(("path", "body", "field"), MEANINGLESS)
def test_physically_meaningless_values_are_refused_up_front(
    api: httpx.Client, path: str, body: dict, field: str
) -> None:
    r = _post(api, path, body)
    assert r.status_code == 422, (r.status_code, r.text[:500])
    assert any(f.startswith(field) for f in _fields(r)), r.json()


UNBOUNDED = [
    # an experiment without duration_s runs its reference's length: 10000 × 3600 s
    ("/experiments", {"reference": {"kind": "random_steps", "n": 10000, "hold_s": 3600}}, "body.reference"),
    (
        "/experiments",
        {"reference": {"kind": "steps", "targets": [[0.1, 0.1]] * 2, "hold_s": 3600}},
        "body.reference",
    ),
    ("/experiments", {"reference": {"kind": "sine", "duration": 36000}}, "body.reference"),
    ("/experiments", {"reference": {"kind": "ramp", "period_s": [0, 1]}}, "body.reference"),
    (
        "/experiments",
        {"reference": {"kind": "random_steps", "bound": 0.01, "min_jump": 3.0}},
        "body.reference",
    ),
    (
        "/datasets",
        {"plant": "analytical", "runs": 1, "duration_s": 1, "signal": {"hold_min": 1e-9}},
        "body.signal",
    ),
    (
        "/datasets",
        {"plant": "analytical", "runs": 1, "duration_s": 1, "signal": {"channels": 10**6}},
        "body.signal",
    ),
]


@pytest.mark.parametrize(("path", "body", "field"), UNBOUNDED)
def test_unbounded_sizes_and_durations_are_refused(
    api: httpx.Client, path: str, body: dict, field: str
) -> None:
    r = _post(api, path, body)
    assert r.status_code == 422, (r.status_code, r.text[:500])
    assert any(f.startswith(field) for f in _fields(r)), r.json()


@pytest.mark.parametrize(
    "overrides",
    [
        {"net": {"x_hidden": 10**6}},
        {"net": {"arch": "paper", "x_layers": 1000}},
        {"batch_size": 10**9},
        {"stages": [{"horizon": 5, "epochs": 10**6}]},
        {"stages": [{"horizon": 10**6, "epochs": 1}]},
        {"val_windows": 10**9},
        {"batch_size": True},
        {"batch_size": "10"},
    ],
)
def test_training_overrides_are_bounded(api: httpx.Client, overrides: dict) -> None:
    # validated before the dataset reference is looked at: no dataset is needed for the refusal
    r = _post(api, "/models", {"kind": "surrogate", "dataset_id": 1, "overrides": overrides})
    assert r.status_code == 422, (r.status_code, r.text[:500])
    assert any(f.startswith("body.overrides") for f in _fields(r)), r.json()


def test_a_model_validator_error_names_its_field(api: httpx.Client) -> None:
    r = _post(api, "/datasets", {"plant": "rig", "duration_s": 1})
    assert r.status_code == 422
    errors = r.json()["errors"]
    assert [e["field"] for e in errors] == ["body.runs"], errors
    assert errors[0]["message"] == "required unless preset is given"
    r = _post(api, "/experiments", {"reference": {"kind": "random_steps", "bound": 0.2, "min_jump": 0.5}})
    assert [e["field"] for e in r.json()["errors"]] == ["body.reference.min_jump"], r.json()  # no union tag


def test_a_chunked_body_over_the_limit_gets_413(api: httpx.Client) -> None:
    def chunks() -> Iterator[bytes]:
        yield b'{"plant": "analytical", "runs": 1, "duration_s": 1, "notes": "'
        for _ in range(40):
            yield b"x" * 32_768
        yield b'"}'

    r = api.post("/datasets", content=chunks(), headers={"content-type": "application/json"})
    assert "content-length" not in {k.lower() for k in r.request.headers}
    assert r.status_code == 413, (r.status_code, r.text[:300])
    assert r.headers["content-type"].startswith("application/problem+json")
    # a chunked body under the limit still works
    small = iter([b'{"kind": "sleep", ', b'"seconds": 0.1, "steps": 1}'])
    assert api.post("/jobs", content=small, headers={"content-type": "application/json"}).status_code == 202


# ------------------------------------------------------------------- recording and errors (no service needed)
def test_a_stored_job_error_never_carries_sql() -> None:
    raw = (
        "could not record the results: IntegrityError: (sqlite3.IntegrityError) NOT NULL constraint failed: "
        "metric_points.value\n[SQL: INSERT INTO metric_points (record_type, value) VALUES (?, ?)]\n"
        "[parameters: ('experiment', None)]\n(Background on this error at: https://sqlalche.me/e/20/gkpj)"
    )
    shown = public_error(raw)
    assert shown == f"could not record the results: {DB_ERROR_TEXT}"
    for leak in ("SQL", "INSERT", "metric_points", "sqlite3", "sqlalche.me", "constraint"):
        assert leak not in shown
    assert public_error("ValueError: steps: must be positive") == "ValueError: steps: must be positive"


def test_a_diverging_run_is_recorded_with_null_metrics_and_reasons(tmp_path: Path) -> None:
    rows, reasons = finite_point_rows(
        [{"record_type": "experiment", "record_id": 1, "name": "err", "step": i, "value": v}
         for i, v in enumerate([0.1, math.inf, math.nan, 0.2])]
    )  # fmt: skip
    assert [r["value"] for r in rows] == [0.1, 0.2] and list(reasons) == ["series.err"]
    with record("experiment", params={}, data_dir=tmp_path) as rec:
        rec.set_metrics({"itae": math.inf, "tracking_error_rad": float("nan"), "steps": 3})
        rec.add_series("error", [(0, 0.5), (1, math.inf), (2, math.nan)])
        rid = rec.id
    import sqlite3

    with sqlite3.connect(tmp_path / "softmpc.db") as db:
        status, metrics = db.execute(
            "SELECT status, metrics FROM experiments WHERE id = ?", (rid,)
        ).fetchone()
        points = db.execute("SELECT value FROM metric_points WHERE record_id = ?", (rid,)).fetchall()
    metrics = json.loads(metrics)
    assert status == "succeeded" and points == [(0.5,)]
    assert metrics["itae"] is None and metrics["tracking_error_rad"] is None and metrics["steps"] == 3
    assert "inf" in metrics["null_reasons"]["itae"] and "nan" in metrics["null_reasons"]["tracking_error_rad"]
    assert metrics["null_reasons"]["series.error"].startswith("2 non-finite")


def test_an_interrupted_recording_says_what_it_kept(tmp_path: Path) -> None:
    with pytest.raises(KeyboardInterrupt), record("dataset", params={}, data_dir=tmp_path) as rec:
        rid = rec.id
        raise KeyboardInterrupt
    import sqlite3

    with sqlite3.connect(tmp_path / "softmpc.db") as db:
        (error,) = db.execute("SELECT error FROM datasets WHERE id = ?", (rid,)).fetchone()
    assert error == "interrupted (Ctrl-C); nothing was kept (no file had been written)"
