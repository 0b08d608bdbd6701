"""MCAP export (core.data.mcap): every topic's message count, time range and content, read back with the
``mcap`` reader, from an experiment's artifacts and from reproduce output folders."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader

from core.data.mcap import (
    ExportError,
    iter_mcap,
    load_experiments,
    prepare_export,
    save_plan,
    tip_quaternion,
    write_mcap,
)
from core.experiments.runner import ExperimentResult
from core.physics.kinematics import rotation, tip_position

N, T, DT = 25, 4, 0.02
STEP_TOPICS = ("/state", "/command", "/reference", "/plan", "/timing", "/metrics", "/tf", "/scene")


def _result(seed: int = 0, *, truth: bool = True) -> ExperimentResult:
    rng = np.random.default_rng(seed)
    t = np.arange(N) * DT
    x_meas = rng.uniform(-0.5, 0.5, (N, 8))
    x_meas[:, :4] = rng.uniform(8, 400, (N, 4))
    return ExperimentResult(
        t=t,
        ref=np.tile([0.3, -0.2], (N, 1)),
        x_meas=x_meas,
        x_true=x_meas + 0.01 if truth else None,
        u=rng.uniform(8, 400, (N, 4)),
        cost=rng.uniform(0, 1, N),
        plan=rng.uniform(-0.6, 0.6, (N, T + 1, 2)),
        step_time_s=rng.uniform(0.001, 0.03, N),
        deadline_miss=rng.uniform(0, 1, N) > 0.5,
        segments=np.array([0.0]),
        metrics={"mean_error": 0.25, "itae": 0.1},
        meta={"name": "tiny", "controller": {"dt": DT, "horizon": T}},
    )


def _write_experiment_dir(
    res: ExperimentResult, out: Path, extra: dict[str, np.ndarray] | None = None
) -> Path:
    out.mkdir(parents=True)
    cols = {**res.columns(), **(extra or {})}
    pq.write_table(pa.table(cols), out / "timeseries.parquet")
    (out / "result.json").write_text(json.dumps({"metrics": res.metrics, "meta": res.meta}))
    save_plan(res.plan, out)
    return out


def _read(data: bytes) -> tuple[Any, dict[str, list[tuple[int, dict[str, Any]]]]]:
    reader = make_reader(io.BytesIO(data))
    by_topic: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    for _schema, channel, msg in reader.iter_messages(log_time_order=True):
        by_topic.setdefault(channel.topic, []).append((msg.log_time, json.loads(msg.data)))
    return reader, by_topic


def test_an_experiment_exports_every_topic_with_its_count_time_range_and_values(tmp_path: Path) -> None:
    res = _result()
    src = _write_experiment_dir(res, tmp_path / "exp")
    out = tmp_path / "exp.mcap"
    stats = write_mcap(load_experiments(src), out)
    reader, by_topic = _read(out.read_bytes())
    assert set(by_topic) == {*STEP_TOPICS, "/metrics/summary"}
    end_ns = round(res.t[-1] * 1e9)
    for topic in STEP_TOPICS:
        times = [ts for ts, _ in by_topic[topic]]
        assert len(times) == N and times[0] == 0 and times[-1] == end_ns, topic
        assert stats[topic].count == N and (stats[topic].start_ns, stats[topic].end_ns) == (0, end_ns)
    assert [ts for ts, _ in by_topic["/metrics/summary"]] == [end_ns]
    assert by_topic["/metrics/summary"][0][1]["metrics"] == res.metrics
    summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == len(STEP_TOPICS) * N + 1
    schemas = {summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert {"foxglove.FrameTransforms", "foxglove.SceneUpdate", "softmpc.State"} <= schemas
    assert all(c.message_encoding == "json" for c in summary.channels.values())
    assert all(s.encoding == "jsonschema" for s in summary.schemas.values())

    k = 7
    state = by_topic["/state"][k][1]
    assert state["measured"]["p2"] == pytest.approx(res.x_meas[k, 1])
    assert state["true"]["v"] == pytest.approx(res.x_true[k, 7])  # type: ignore[index]
    assert state["timestamp"] == {"sec": 0, "nsec": round(res.t[k] * 1e9)}
    assert by_topic["/command"][k][1]["pressures_kpa"] == pytest.approx(res.u[k].tolist())
    plan = by_topic["/plan"][k][1]
    assert plan["u"] == pytest.approx(res.plan[k, :, 0], abs=1e-6) and plan["dt"] == DT
    assert plan["u_end"] == pytest.approx(res.plan[k, -1, 0], abs=1e-6)
    timing = by_topic["/timing"][k][1]
    assert timing["step_time_ms"] == pytest.approx(res.step_time_s[k] * 1e3)
    assert timing["deadline_miss"] is bool(res.deadline_miss[k])
    err = np.linalg.norm(res.ref - res.q, axis=1)
    metrics = by_topic["/metrics"][k][1]
    assert metrics["tracking_error"] == pytest.approx(err[k])
    assert metrics["mean_error"] == pytest.approx(err[: k + 1].mean())
    tfs = by_topic["/tf"][k][1]["transforms"]
    assert [(f["parent_frame_id"], f["child_frame_id"]) for f in tfs] == [
        ("base", "tip"),
        ("base", "tip_true"),
    ]
    tip = tip_position(res.x_meas[k, 6:8])
    assert [tfs[0]["translation"][a] for a in "xyz"] == pytest.approx(tip.tolist())
    scene = by_topic["/scene"][k][1]["entities"]
    assert [e["id"] for e in scene] == ["body", "plan"]
    assert len(scene[1]["lines"][0]["points"]) == T + 1
    assert [m.name for m in reader.iter_metadata()] == ["softmpc"]
    assert [a.name for a in reader.iter_attachments()] == ["tiny/result.json"]


def test_the_streamed_file_is_the_written_file(tmp_path: Path) -> None:
    src = _write_experiment_dir(_result(), tmp_path / "exp")
    exps = load_experiments(src)
    buf = io.BytesIO()
    write_mcap(exps, buf)
    chunks = list(iter_mcap(exps))
    assert len(chunks) >= 2 and b"".join(chunks) == buf.getvalue()


def test_tip_quaternion_is_the_kinematics_rotation() -> None:
    q = np.random.default_rng(3).uniform(-1.5, 1.5, (50, 2))
    q[0] = 0.0
    x, y, z, w = tip_quaternion(q).T
    r = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
    np.testing.assert_allclose(r, rotation(q), atol=1e-12)


def test_event_and_unknown_columns_get_their_own_topics(tmp_path: Path) -> None:
    swap = np.zeros(N)
    swap[[5, 20]] = 1.0
    extra = {"model_swap": swap, "plan_age_s": np.full(N, 0.004), "residual": np.arange(N, dtype=float)}
    src = _write_experiment_dir(_result(truth=False), tmp_path / "exp", extra)
    _reader, by_topic = _read(_bytes(load_experiments(src)))
    assert [ts for ts, _ in by_topic["/events"]] == [round(5 * DT * 1e9), round(20 * DT * 1e9)]
    assert by_topic["/events"][0][1]["kind"] == "model_swap"
    assert by_topic["/timing"][0][1]["plan_age_s"] == pytest.approx(0.004)
    assert [m["residual"] for _, m in by_topic["/extra"]] == list(range(N))
    assert "true" not in by_topic["/state"][0][1]
    assert len(by_topic["/tf"][0][1]["transforms"]) == 1


def _bytes(exps: Any, **kw: Any) -> bytes:
    buf = io.BytesIO()
    write_mcap(exps, buf, **kw)
    return buf.getvalue()


def _reproduce_dir(out: Path, names: tuple[str, ...], seed: int, plans: tuple[str, ...] = ()) -> Path:
    for i, name in enumerate(names):
        res = _result(seed + i)
        res.write_csv(out / "timeseries" / f"{name}.csv")
        if name in plans:
            save_plan(res.plan, out / "timeseries", f"{name}.plan.npy")
    results = {"experiments": {n: {"mean_error": 0.1 * (i + 1)} for i, n in enumerate(names)},
               "controller": {"dt": DT}, "preset": "smoke", "seed": seed}  # fmt: skip
    (out / "results.json").write_text(json.dumps(results))
    return out


def test_a_reproduce_folder_exports_all_its_experiments_under_their_names(tmp_path: Path) -> None:
    src = _reproduce_dir(tmp_path / "paper", ("rig_surrogate", "rig_combined"), seed=0)
    exps = load_experiments(src)
    assert [e.name for e in exps] == ["rig_surrogate", "rig_combined"]
    _reader, by_topic = _read(_bytes(exps))
    for name in ("rig_surrogate", "rig_combined"):
        for topic in STEP_TOPICS:
            assert len(by_topic[f"/{name}{topic}"]) == N
        summary = by_topic[f"/{name}/metrics/summary"]
        assert summary[0][0] == round(_result().t[-1] * 1e9)
    assert by_topic["/rig_combined/metrics/summary"][0][1]["metrics"] == {"mean_error": pytest.approx(0.2)}
    # no plan.npy in a reproduce folder: the horizon end only, and the scene has the body alone
    assert (
        "u" not in by_topic["/rig_combined/plan"][0][1] and by_topic["/rig_combined/plan"][0][1]["dt"] == DT
    )
    tips = {f["child_frame_id"] for f in by_topic["/rig_combined/tf"][0][1]["transforms"]}
    assert tips == {"rig_combined/tip", "rig_combined/tip_true"}
    assert len(by_topic) == 2 * (len(STEP_TOPICS) + 1)


def test_a_fanned_out_reproduce_folder_exports_every_combination(tmp_path: Path) -> None:
    for seed in (0, 1):
        _reproduce_dir(tmp_path / "many" / f"seed-{seed}_instance-default", ("rig_combined",), seed)
    (tmp_path / "many" / "aggregate.json").write_text("{}")
    exps = load_experiments(tmp_path / "many")
    assert [e.name for e in exps] == [
        "seed-0_instance-default/rig_combined",
        "seed-1_instance-default/rig_combined",
    ]
    _reader, by_topic = _read(_bytes(exps))
    assert len(by_topic["/seed-1_instance-default/rig_combined/state"]) == N


def test_bad_sources_name_the_path(tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="no experiment"):
        load_experiments(tmp_path)
    with pytest.raises(ExportError, match="not a directory"):
        load_experiments(tmp_path / "missing")
    src = _write_experiment_dir(_result(), tmp_path / "exp")
    np.save(src / "plan.npy", np.zeros((3, 2)))
    with pytest.raises(ExportError, match=r"plan\.npy"):
        load_experiments(src)
    (src / "plan.npy").unlink()
    with pytest.raises(ExportError, match="wall-clock start is unknown"):
        prepare_export(src, wall_clock=True)


def test_wall_clock_epoch_shifts_every_log_time(tmp_path: Path) -> None:
    from datetime import datetime

    src = _write_experiment_dir(_result(), tmp_path / "exp")
    plan = prepare_export(src, started_at=datetime(2026, 1, 2, 3, 4, 5, 123456), wall_clock=True)
    assert plan.epoch_ns == 1767323045_123456000 and plan.metadata["started_at"].startswith(
        "2026-01-02T03:04:05"
    )
    _reader, by_topic = _read(_bytes(plan.experiments, epoch_ns=plan.epoch_ns))
    assert by_topic["/state"][0][0] == plan.epoch_ns
    assert by_topic["/state"][-1][0] == plan.epoch_ns + round(_result().t[-1] * 1e9)
    assert by_topic["/state"][0][1]["timestamp"] == {"sec": 1767323045, "nsec": 123456000}


def test_every_message_is_valid_against_its_channel_schema(tmp_path: Path) -> None:
    jsonschema = pytest.importorskip("jsonschema")
    res = _result()
    res.cost[3] = np.nan  # a non-finite value becomes null, which the schema allows (JSON has no NaN)
    swap = np.zeros(N)
    swap[4] = 1.0
    src = _write_experiment_dir(res, tmp_path / "exp", {"model_swap": swap, "residual": np.ones(N)})
    reader = make_reader(io.BytesIO(_bytes(load_experiments(src))))
    checked: dict[str, int] = {}
    for schema, channel, msg in reader.iter_messages():
        assert schema is not None
        body = json.loads(msg.data)
        jsonschema.validate(body, json.loads(schema.data))
        checked[channel.topic] = checked.get(channel.topic, 0) + 1
    assert checked["/events"] == 1 and checked["/extra"] == N and len(checked) == len(STEP_TOPICS) + 3
    plan3 = [json.loads(m.data) for _s, c, m in reader.iter_messages(topics=["/plan"])][3]
    assert plan3["cost"] is None


def test_a_reproduce_folder_with_plan_files_exports_the_whole_predicted_path(tmp_path: Path) -> None:
    src = _reproduce_dir(
        tmp_path / "paper", ("rig_surrogate", "rig_combined"), seed=0, plans=("rig_combined",)
    )
    _reader, by_topic = _read(_bytes(load_experiments(src)))
    plan = by_topic["/rig_combined/plan"][2][1]
    assert plan["u"] == pytest.approx(_result(1).plan[2, :, 0], abs=1e-6)
    assert [e["id"] for e in by_topic["/rig_combined/scene"][0][1]["entities"]] == [
        "rig_combined/body",
        "rig_combined/plan",
    ]
    assert "u" not in by_topic["/rig_surrogate/plan"][0][1]  # no plan file: the horizon's end only


def test_a_directory_without_result_json_takes_the_records_metrics(tmp_path: Path) -> None:
    src = _write_experiment_dir(_result(), tmp_path / "child")
    (src / "result.json").unlink()  # a pipeline's child experiment has its time series only
    plan = prepare_export(src, record_metrics={"mean_error": 0.5})
    _reader, by_topic = _read(_bytes(plan.experiments))
    assert by_topic["/metrics/summary"][0][1]["metrics"] == {"mean_error": 0.5}
    own = prepare_export(
        _write_experiment_dir(_result(), tmp_path / "own"), record_metrics={"mean_error": 0.5}
    )
    assert own.experiments[0].metrics == _result().metrics  # result.json wins where there is one
