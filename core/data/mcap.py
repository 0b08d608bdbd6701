"""MCAP export of recorded experiments, for Foxglove and PlotJuggler.

Every message is JSON on a channel with a JSON schema (``message_encoding="json"``, schema encoding
``jsonschema``); only the ``mcap`` package is needed. Topics (``PREFIX`` is empty for one experiment, ``/<name>``
when a file holds several, e.g. a reproduce folder's ``/rig_combined``):

=====================  ==========================  ===================================================================
topic                  schema                      one message per control step unless noted
=====================  ==========================  ===================================================================
PREFIX/state           softmpc.State               ``measured`` and (where the plant has one) ``true`` state:
                                                   p1..p4 kPa, du, dv rad/s, u, v rad
PREFIX/command         softmpc.Command             p_ref1..p_ref4 kPa (the command computed at t)
PREFIX/reference       softmpc.Reference           u, v rad
PREFIX/plan            softmpc.Plan                the best member's predicted angles over the horizon ``u``, ``v``
                                                   (T+1,) rad every ``dt`` s when the full plan was recorded
                                                   (``plan.npy``), always ``u_end``, ``v_end`` and ``cost``
PREFIX/timing          softmpc.Timing              step_time_ms, deadline_miss, and where recorded state_seq,
                                                   latency_s, plan_age_s, send_lag_s, plan_lead_s
PREFIX/metrics         softmpc.Metrics             tracking_error rad (|ref − q|), running mean_error rad, cost, and
                                                   where recorded model_error_1 / model_error_h rad (the applied
                                                   plan's one-step and horizon-end error), model_version, settings_version
PREFIX/metrics/summary softmpc.Summary             one message at the last step: the run's summary metrics
PREFIX/tf              foxglove.FrameTransforms    ``base`` → ``tip`` (measured) and ``tip_true`` (PCC kinematics)
PREFIX/scene           foxglove.SceneUpdate        the joint's centre line and the predicted tip path, in ``base``
PREFIX/events          softmpc.Event               only where a run recorded events: model swaps (kind ``model``),
                                                   refit gate decisions (``refit``), planner changes ...
PREFIX/extra           softmpc.Extra               only where the time series has columns not listed above
=====================  ==========================  ===================================================================

Log (and publish) times are ``epoch_ns + round(t · 1e9)`` with t the experiment time (s, 0 at the first step);
``epoch_ns`` defaults to 0, so times are experiment time, identical on every export; the wall-clock start, where
known, is in the file's ``softmpc`` metadata record. Each experiment's ``result.json`` is attached.

Sources (:func:`load_experiments`): an experiment's artifact directory (``timeseries.parquet`` or
``timeseries.csv`` with the columns of :meth:`core.experiments.runner.ExperimentResult.columns`, ``result.json``
and optionally ``plan.npy`` (N, T+1, 2) rad), a ``softmpc reproduce`` output folder (``results.json`` +
``timeseries/<name>.csv`` and optionally ``timeseries/<name>.plan.npy`` and ``<name>.events.json``: all its
experiments; a ``reproduce --adapt`` folder with ``adapt.json`` alike) or a fanned-out reproduce folder (``seed-S_instance-I/`` folders:
topics ``/seed-S_instance-I/<name>/...``).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import IO, Any

import numpy as np

from core.physics.kinematics import tip_position
from core.state import INPUT_NAMES, STATE_NAMES

#: Optional artifact: the best member's predicted angles of every step, (N, T+1, 2) rad, float32.
PLAN_FILE = "plan.npy"
TIMESERIES_FILES = ("timeseries.parquet", "timeseries.csv")
#: Columns that go to /timing besides step_time_ms and deadline_miss (where a run records them).
TIMING_PATTERN = re.compile(
    r"(plan_age|plan_lead|latency|send_lag|state_seq|jitter|ticks_skipped)", re.IGNORECASE
)
#: Columns that go to /metrics where a run records them: the closed-loop model errors (rad) and the model version.
MODEL_COLUMNS = ("model_error_1", "model_error_h", "model_version", "settings_version")
#: Columns read as events (a nonzero value at a step is one /events message), e.g. a model swap.
EVENT_PATTERN = re.compile(r"^(event.*|.*swap.*)$", re.IGNORECASE)
#: Joint length (m) for the kinematics shown in /tf and /scene (the kinematics module's default).
JOINT_LENGTH_M = 0.21
BODY_POINTS = 11
LIBRARY = "softmpc core.data.mcap"


class ExportError(ValueError):
    """Bad input for an export: the message names the path or field."""


@dataclass
class RecordedExperiment:
    """One recorded closed-loop run, as read back from its artifacts.

    name: used as the topic prefix when a file holds several runs; columns: per-step columns (the
    ExperimentResult.columns layout, ``t`` s first); metrics: summary metrics; meta: the run's metadata
    (``result.json`` ``meta``); plan: (N, T+1, 2) rad predicted angles or None; plan_dt: s between plan points;
    result_json: the raw ``result.json`` text (attached to the file) or "".
    """

    name: str
    columns: dict[str, np.ndarray]
    metrics: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    plan: np.ndarray | None = None
    plan_dt: float | None = None
    result_json: str = ""

    @property
    def steps(self) -> int:
        return len(self.columns["t"])


# --------------------------------------------------------------------------------------------- loading


def _read_table(path: Path) -> dict[str, np.ndarray]:
    try:
        if path.suffix == ".parquet":
            import pyarrow.parquet as pq

            table = pq.read_table(path)
        else:
            import pyarrow.csv as pacsv

            table = pacsv.read_csv(path)
    except Exception as exc:  # pyarrow raises several types for unreadable files
        raise ExportError(f"{path}: not a readable time series ({exc})".splitlines()[0]) from exc
    import pyarrow as pa

    # numeric columns only: a text column (the planner's kind per row) is named in the run's events instead
    cols = {
        n: np.asarray(table.column(n).to_numpy(zero_copy_only=False), dtype=float)
        for n in table.column_names
        if not (pa.types.is_string(table.column(n).type) or pa.types.is_large_string(table.column(n).type))
    }
    if "t" not in cols:
        raise ExportError(f"{path}: the time series has no 't' column")
    return cols


def _load_json(path: Path) -> tuple[dict[str, Any], str]:
    if not path.is_file():
        return {}, ""
    text = path.read_text()
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ExportError(f"{path}: not valid JSON ({exc.msg})") from exc
    if not isinstance(data, dict):
        raise ExportError(f"{path}: must hold a JSON object")
    return data, text


def _plan_dt(controller: Any) -> float | None:
    if isinstance(controller, dict) and isinstance(controller.get("dt"), int | float):
        return float(controller["dt"])
    return None


def save_plan(plan: np.ndarray, directory: str | Path, name: str = PLAN_FILE) -> Path:
    """Save an experiment's predicted angles (N, T+1, 2) rad as ``directory/name`` (float32) for the export.

    name: ``plan.npy`` in an experiment's artifact directory, ``<experiment>.plan.npy`` beside a reproduce
    folder's ``timeseries/<experiment>.csv``.
    """
    plan = np.asarray(plan)
    if plan.ndim != 3 or plan.shape[2] != 2:
        raise ExportError(f"plan: shape {plan.shape} is not (N, T+1, 2)")
    path = Path(directory) / name
    np.save(path, plan.astype(np.float32))
    return path


def _load_plan(path: Path, n: int) -> np.ndarray | None:
    if not path.is_file():
        return None
    plan = np.asarray(np.load(path), dtype=float)
    if plan.ndim != 3 or plan.shape[0] != n or plan.shape[2] != 2:
        raise ExportError(f"{path}: shape {plan.shape} is not ({n}, T+1, 2)")
    return plan


def load_experiment_dir(path: str | Path, name: str | None = None) -> RecordedExperiment:
    """One experiment's artifact directory (``timeseries.parquet`` or ``.csv``, ``result.json``, ``plan.npy``)."""
    path = Path(path)
    ts = next((path / f for f in TIMESERIES_FILES if (path / f).is_file()), None)
    if ts is None:
        raise ExportError(f"{path}: no timeseries.parquet or timeseries.csv")
    cols = _read_table(ts)
    result, text = _load_json(path / "result.json")
    meta: dict[str, Any] = result["meta"] if isinstance(result.get("meta"), dict) else {}
    plan = _load_plan(path / PLAN_FILE, len(cols["t"]))
    return RecordedExperiment(
        name=name or str(meta.get("name") or path.name),
        columns=cols,
        metrics=dict(result.get("metrics") or {}),
        meta=dict(meta),
        plan=plan,
        plan_dt=_plan_dt(meta.get("controller")),
        result_json=text,
    )


def load_reproduce_dir(path: str | Path, prefix: str = "") -> list[RecordedExperiment]:
    """Every experiment of a ``softmpc reproduce`` output folder (``results.json`` + ``timeseries/*.csv``)."""
    path = Path(path)
    name = "results.json" if (path / "results.json").is_file() else "adapt.json"
    results, _text = _load_json(path / name)
    ran: dict[str, Any] = results["experiments"] if isinstance(results.get("experiments"), dict) else {}
    files = {p.stem: p for p in sorted((path / "timeseries").glob("*.csv"))}
    order = [n for n in ran if n in files] + [n for n in files if n not in ran]
    dt = _plan_dt(results.get("controller")) or (0.02 if name == "adapt.json" else None)
    out = []
    for n in order:
        metrics = dict(ran.get(n) or ran.get(n.removeprefix("adapt_")) or {})
        meta = {
            "name": n,
            "preset": results.get("preset"),
            "seed": results.get("seed"),
            "rig": results.get("rig"),
        }
        cols = _read_table(files[n])
        ev_file = (
            path / "timeseries" / f"{n}.events.json"
        )  # model swaps and refit decisions (reproduce --adapt)
        if ev_file.is_file():
            meta["events"] = json.loads(ev_file.read_text())
        out.append(
            RecordedExperiment(
                name=f"{prefix}{n}",
                columns=cols,
                metrics=metrics,
                meta=meta,
                plan=_load_plan(path / "timeseries" / f"{n}.plan.npy", len(cols["t"])),
                plan_dt=dt,
                result_json=json.dumps({"metrics": metrics, "meta": meta}, indent=2, default=str),
            )
        )
    return out


def load_experiments(path: str | Path) -> list[RecordedExperiment]:
    """The experiments under ``path``: an experiment directory, a reproduce folder or a fanned-out one."""
    path = Path(path)
    if not path.is_dir():
        raise ExportError(f"{path}: not a directory")
    if any((path / f).is_file() for f in TIMESERIES_FILES):
        return [load_experiment_dir(path)]
    if ((path / "results.json").is_file() or (path / "adapt.json").is_file()) and (
        path / "timeseries"
    ).is_dir():
        found = load_reproduce_dir(path)
    else:
        found = []
        for sub in sorted(p for p in path.iterdir() if p.is_dir()):
            if (sub / "results.json").is_file() and (sub / "timeseries").is_dir():
                found += load_reproduce_dir(sub, prefix=f"{sub.name}/")
    if not found:
        raise ExportError(
            f"{path}: no experiment (timeseries.parquet/csv + result.json) or reproduce output "
            "(results.json + timeseries/*.csv)"
        )
    return found


# --------------------------------------------------------------------------------------------- schemas


def _obj(props: dict[str, Any], required: Sequence[str] = (), title: str | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "object", "properties": props}
    if title:
        out["title"] = title
    if required:
        out["required"] = list(required)
    return out


NUM = {"type": "number"}
NUMS = {"type": "array", "items": NUM}
#: softmpc.* values: null where the recorded value is not finite (JSON has no NaN)
VAL = {"type": ["number", "null"]}
VALS = {"type": "array", "items": VAL}
TIME = _obj(
    {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}}, title="time"
)
VEC3 = _obj({"x": NUM, "y": NUM, "z": NUM}, ("x", "y", "z"), "foxglove.Vector3")
QUAT = _obj({"x": NUM, "y": NUM, "z": NUM, "w": NUM}, ("x", "y", "z", "w"), "foxglove.Quaternion")
COLOR = _obj({"r": NUM, "g": NUM, "b": NUM, "a": NUM}, ("r", "g", "b", "a"), "foxglove.Color")
POSE = _obj({"position": VEC3, "orientation": QUAT}, ("position", "orientation"), "foxglove.Pose")
STATE_OBJ = _obj({n: VAL for n in STATE_NAMES}, STATE_NAMES)
FRAME_TRANSFORM = _obj(
    {
        "timestamp": TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": VEC3,
        "rotation": QUAT,
    },
    ("timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"),
    "foxglove.FrameTransform",
)
LINE = _obj(
    {
        "type": {"type": "integer", "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST"},
        "pose": POSE,
        "thickness": NUM,
        "scale_invariant": {"type": "boolean"},
        "points": {"type": "array", "items": VEC3},
        "color": COLOR,
        "colors": {"type": "array", "items": COLOR},
        "indices": {"type": "array", "items": {"type": "integer"}},
    },
    ("type", "pose", "thickness", "scale_invariant", "points", "color", "colors", "indices"),
    "foxglove.LinePrimitive",
)
_ARR = {"type": "array", "items": {"type": "object"}}
ENTITY = _obj(
    {
        "timestamp": TIME,
        "frame_id": {"type": "string"},
        "id": {"type": "string"},
        "lifetime": _obj({"sec": {"type": "integer"}, "nsec": {"type": "integer"}}, title="duration"),
        "frame_locked": {"type": "boolean"},
        "metadata": _ARR,
        "arrows": _ARR,
        "cubes": _ARR,
        "spheres": _ARR,
        "cylinders": _ARR,
        "lines": {"type": "array", "items": LINE},
        "triangles": _ARR,
        "texts": _ARR,
        "models": _ARR,
    },
    ("timestamp", "frame_id", "id", "lifetime", "frame_locked", "lines"),
    "foxglove.SceneEntity",
)

SCHEMAS: dict[str, dict[str, Any]] = {
    "softmpc.State": _obj(
        {"timestamp": TIME, "t": NUM, "measured": STATE_OBJ, "true": STATE_OBJ},
        ("timestamp", "t", "measured"),
    ),
    "softmpc.Command": _obj(
        {"timestamp": TIME, "t": NUM, **{n: VAL for n in INPUT_NAMES}, "pressures_kpa": VALS},
        ("timestamp", "t", *INPUT_NAMES),
    ),
    "softmpc.Reference": _obj(
        {"timestamp": TIME, "t": NUM, "u": VAL, "v": VAL}, ("timestamp", "t", "u", "v")
    ),
    "softmpc.Plan": _obj(
        {
            "timestamp": TIME,
            "t": NUM,
            "dt": VAL,
            "u": VALS,
            "v": VALS,
            "u_end": VAL,
            "v_end": VAL,
            "cost": VAL,
        },
        ("timestamp", "t", "u_end", "v_end"),
    ),
    "softmpc.Timing": _obj(
        {"timestamp": TIME, "t": NUM, "step_time_ms": VAL, "deadline_miss": {"type": "boolean"}},
        ("timestamp", "t"),
    ),
    "softmpc.Metrics": _obj(
        {
            "timestamp": TIME,
            "t": NUM,
            "tracking_error": VAL,
            "mean_error": VAL,
            "cost": VAL,
            "model_error_1": VAL,
            "model_error_h": VAL,
            "model_version": VAL,
            "settings_version": VAL,
        },
        ("timestamp", "t", "tracking_error", "mean_error"),
    ),
    "softmpc.Summary": _obj(
        {"timestamp": TIME, "t": NUM, "metrics": {"type": "object"}}, ("timestamp", "metrics")
    ),
    "softmpc.Event": _obj(
        {"timestamp": TIME, "t": NUM, "kind": {"type": "string"}, "value": VAL, "detail": {"type": "object"}},
        ("timestamp", "t", "kind"),
    ),
    "softmpc.Extra": _obj({"timestamp": TIME, "t": NUM}, ("timestamp", "t")),
    "foxglove.FrameTransforms": _obj(
        {"transforms": {"type": "array", "items": FRAME_TRANSFORM}},
        ("transforms",),
        "foxglove.FrameTransforms",
    ),
    "foxglove.SceneUpdate": _obj(
        {"deletions": _ARR, "entities": {"type": "array", "items": ENTITY}},
        ("deletions", "entities"),
        "foxglove.SceneUpdate",
    ),
}

#: topic suffix → schema name (the order topics are registered in).
TOPICS: dict[str, str] = {
    "/state": "softmpc.State",
    "/command": "softmpc.Command",
    "/reference": "softmpc.Reference",
    "/plan": "softmpc.Plan",
    "/timing": "softmpc.Timing",
    "/metrics": "softmpc.Metrics",
    "/metrics/summary": "softmpc.Summary",
    "/tf": "foxglove.FrameTransforms",
    "/scene": "foxglove.SceneUpdate",
    "/events": "softmpc.Event",
    "/extra": "softmpc.Extra",
}


# --------------------------------------------------------------------------------------------- messages


def tip_quaternion(q: np.ndarray) -> np.ndarray:
    """Tip orientation (..., 4) as (x, y, z, w) from angles q (..., 2) rad: the rotation vector is (u, v, 0)."""
    q = np.asarray(q, dtype=float)
    phi = np.sqrt((q * q).sum(-1))
    k = 0.5 * np.sinc(phi / (2 * np.pi))  # sin(φ/2)/φ, finite at φ = 0
    return np.stack([k * q[..., 0], k * q[..., 1], np.zeros_like(phi), np.cos(phi / 2)], -1)


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


def stamp(ns: int) -> dict[str, int]:
    """A log time (ns) as the ``timestamp`` every message carries: {``sec``, ``nsec``}."""
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _vec(p: Sequence[float] | np.ndarray) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


_IDENTITY = {
    "position": {"x": 0.0, "y": 0.0, "z": 0.0},
    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
}


def _line(points: np.ndarray, rgba: tuple[float, float, float, float], thickness: float) -> dict[str, Any]:
    return {
        "type": 0,
        "pose": _IDENTITY,
        "thickness": thickness,
        "scale_invariant": False,
        "points": [_vec(p) for p in points],
        "color": dict(zip("rgba", rgba, strict=True)),
        "colors": [],
        "indices": [],
    }


def _entity(stamp: dict[str, int], frame: str, eid: str, lines: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "timestamp": stamp,
        "frame_id": frame,
        "id": eid,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
        "arrows": [],
        "cubes": [],
        "spheres": [],
        "cylinders": [],
        "lines": lines,
        "triangles": [],
        "texts": [],
        "models": [],
    }


def _transform(
    stamp: dict[str, int], parent: str, child: str, pos: np.ndarray, quat: np.ndarray
) -> dict[str, Any]:
    return {
        "timestamp": stamp,
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": _vec(pos),
        "rotation": dict(zip("xyzw", quat.tolist(), strict=True)),
    }


def _col(cols: dict[str, np.ndarray], name: str, n: int) -> list[float]:
    return cols[name].tolist() if name in cols else [math.nan] * n


def _experiment_messages(
    exp: RecordedExperiment, prefix: str, epoch_ns: int, *, summary: bool = True
) -> Iterator[tuple[str, int, Any]]:
    """(topic, log time ns, message dict) of one experiment, in time order; ``summary``: end with
    ``/metrics/summary``."""
    cols = exp.columns
    n = exp.steps
    if n == 0:
        return
    t = cols["t"]
    times = [epoch_ns + round(float(x) * 1e9) for x in t]
    used = {
        "t",
        "ref_u",
        "ref_v",
        "u",
        "v",
        "cost",
        "plan_u_end",
        "plan_v_end",
        "step_time_ms",
        "deadline_miss",
    }
    meas = {s: _col(cols, f"{s}_meas", n) for s in STATE_NAMES}
    has_true = all(f"true_{s}" in cols for s in STATE_NAMES)
    true = {s: _col(cols, f"true_{s}", n) for s in STATE_NAMES} if has_true else {}
    used |= {f"{s}_meas" for s in STATE_NAMES} | {f"true_{s}" for s in STATE_NAMES} | set(INPUT_NAMES)
    cmd = {s: _col(cols, s, n) for s in INPUT_NAMES}
    ref = np.column_stack([cols.get("ref_u", np.full(n, np.nan)), cols.get("ref_v", np.full(n, np.nan))])
    # the scored angles: true where the plant has a ground truth (the columns u, v), else measured
    q = np.column_stack(
        [cols.get("u", np.asarray(meas["u"], dtype=float)), cols.get("v", np.asarray(meas["v"], dtype=float))]
    )
    q_meas = np.column_stack([meas["u"], meas["v"]])
    err = np.linalg.norm(ref - q, axis=1)
    mean_err = np.cumsum(np.nan_to_num(err)) / np.arange(1, n + 1)
    cost = _col(cols, "cost", n)
    step_ms = _col(cols, "step_time_ms", n)
    miss = _col(cols, "deadline_miss", n)
    # the model's error in closed loop and the model version (a hot swap raises it): on /metrics
    model_cols = [c for c in MODEL_COLUMNS if c in cols]
    used |= set(model_cols)
    timing_cols = [c for c in cols if c not in used and TIMING_PATTERN.search(c)]
    event_cols = [c for c in cols if c not in used and EVENT_PATTERN.match(c)]
    used |= set(timing_cols) | set(event_cols)
    extra_cols = [c for c in cols if c not in used]
    plan_end = np.column_stack([_col(cols, "plan_u_end", n), _col(cols, "plan_v_end", n)])
    if exp.plan is not None:
        plan_end = exp.plan[:, -1, :]
    # kinematics, vectorised: the centre line at BODY_POINTS fractions of the joint, the tip frames, the plan path
    fr = np.linspace(0.0, 1.0, BODY_POINTS)
    body = (
        tip_position(fr[None, :, None] * np.nan_to_num(q)[:, None, :], 1.0)
        * (fr * JOINT_LENGTH_M)[None, :, None]
    )
    tip_m, quat_m = tip_position(np.nan_to_num(q_meas), JOINT_LENGTH_M), tip_quaternion(np.nan_to_num(q_meas))
    tip_t = quat_t = None
    if has_true:
        q_true = np.nan_to_num(np.column_stack([true["u"], true["v"]]))
        tip_t, quat_t = tip_position(q_true, JOINT_LENGTH_M), tip_quaternion(q_true)
    plan_path = tip_position(np.nan_to_num(exp.plan), JOINT_LENGTH_M) if exp.plan is not None else None
    ns = f"{exp.name}/" if prefix else ""
    base = "base"
    child, child_true = f"{ns}tip", f"{ns}tip_true"
    plan_dt = exp.plan_dt

    for k in range(n):
        ns_k = times[k]
        st = stamp(ns_k)
        tk = float(t[k])
        state: dict[str, Any] = {
            "timestamp": st,
            "t": tk,
            "measured": {s: _finite(meas[s][k]) for s in STATE_NAMES},
        }
        if has_true:
            state["true"] = {s: _finite(true[s][k]) for s in STATE_NAMES}
        yield f"{prefix}/state", ns_k, state
        pk = [_finite(cmd[s][k]) for s in INPUT_NAMES]
        yield f"{prefix}/command", ns_k, {"timestamp": st, "t": tk, **dict(zip(INPUT_NAMES, pk, strict=True)),
                                          "pressures_kpa": pk}  # fmt: skip
        yield f"{prefix}/reference", ns_k, {"timestamp": st, "t": tk, "u": _finite(float(ref[k, 0])),
                                            "v": _finite(float(ref[k, 1]))}  # fmt: skip
        plan: dict[str, Any] = {"timestamp": st, "t": tk, "u_end": _finite(float(plan_end[k, 0])),
                                "v_end": _finite(float(plan_end[k, 1])), "cost": _finite(cost[k])}  # fmt: skip
        if exp.plan is not None:
            plan["u"] = [_finite(float(x)) for x in exp.plan[k, :, 0]]
            plan["v"] = [_finite(float(x)) for x in exp.plan[k, :, 1]]
        if plan_dt is not None:
            plan["dt"] = plan_dt
        yield f"{prefix}/plan", ns_k, plan
        timing: dict[str, Any] = {"timestamp": st, "t": tk, "step_time_ms": _finite(step_ms[k])}
        if math.isfinite(miss[k]):
            timing["deadline_miss"] = bool(miss[k])
        for c in timing_cols:
            timing[c] = _finite(float(cols[c][k]))
        yield f"{prefix}/timing", ns_k, timing
        yield f"{prefix}/metrics", ns_k, {"timestamp": st, "t": tk, "tracking_error": _finite(float(err[k])),
                                          "mean_error": float(mean_err[k]), "cost": _finite(cost[k]),
                                          **{c: _finite(float(cols[c][k])) for c in model_cols}}  # fmt: skip
        transforms = [_transform(st, base, child, tip_m[k], quat_m[k])]
        if tip_t is not None and quat_t is not None:
            transforms.append(_transform(st, base, child_true, tip_t[k], quat_t[k]))
        yield f"{prefix}/tf", ns_k, {"transforms": transforms}
        entities = [_entity(st, base, f"{ns}body", [_line(body[k], (0.2, 0.6, 1.0, 1.0), 0.012)])]
        if plan_path is not None:
            entities.append(
                _entity(st, base, f"{ns}plan", [_line(plan_path[k], (1.0, 0.3, 0.8, 1.0), 0.004)])
            )
        yield f"{prefix}/scene", ns_k, {"deletions": [], "entities": entities}
        for c in event_cols:
            v = float(cols[c][k])
            if math.isfinite(v) and v != 0:
                yield f"{prefix}/events", ns_k, {"timestamp": st, "t": tk, "kind": c, "value": v}
        if extra_cols:
            yield f"{prefix}/extra", ns_k, {"timestamp": st, "t": tk,
                                            **{c: _finite(float(cols[c][k])) for c in extra_cols}}  # fmt: skip
    for ev in exp.meta.get("events") or []:  # events recorded in result.json: {"t": s, "kind": ..., ...}
        if isinstance(ev, dict) and isinstance(ev.get("t"), int | float):
            ns_e = epoch_ns + round(float(ev["t"]) * 1e9)
            yield f"{prefix}/events", ns_e, {"timestamp": stamp(ns_e), "t": float(ev["t"]),
                                             "kind": str(ev.get("kind", "event")), "detail": ev}  # fmt: skip
    if not summary:
        return
    metrics = {k: (_finite(float(v)) if isinstance(v, int | float) else v) for k, v in exp.metrics.items()}
    yield f"{prefix}/metrics/summary", times[-1], {"timestamp": stamp(times[-1]), "t": float(t[-1]),
                                                   "metrics": metrics}  # fmt: skip


#: A live frame's metrics (``core.experiments.runner``'s ``on_frame``) that go on /timing, converted ms → s.
_FRAME_TIMING_MS = {"plan_age_ms": "plan_age_s", "latency_ms": "latency_s"}


def _vector(value: Any, n: int) -> np.ndarray | None:
    try:
        a = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return None
    return a if a.shape == (n,) else None


def frame_messages(frame: dict[str, Any], log_ns: int, prefix: str = "") -> list[tuple[str, int, Any]]:
    """(topic, log time ns, message dict) of one live frame of a run — the dicts ``run_closed_loop``'s
    ``on_frame`` receives (``t`` s, ``x_meas`` / ``x_true`` (8,), ``ref`` (2,) rad, ``u`` (4,) kPa, ``plan``
    (T+1, 2) rad, ``metrics``) — on the topics and with the schemas of an exported experiment (:data:`TOPICS`,
    without ``/metrics/summary``), so one Foxglove layout shows a file and a live stream. ``log_ns``: the frame's
    log time (ns); ``metrics`` ``mean_error`` is the run's running mean as the frame has it, ``plan_age_ms`` and
    ``latency_ms`` go on /timing in s, and the other numeric metrics (``deadline_misses``, the run's count so far,
    ``control_dt_ms``, …) on /extra. A frame without ``t`` or a state (8,) gives no message."""
    t = frame.get("t")
    meas = _vector(frame.get("x_meas"), len(STATE_NAMES))
    if not isinstance(t, int | float) or not math.isfinite(float(t)) or meas is None:
        return []
    true = _vector(frame.get("x_true"), len(STATE_NAMES))
    ref = _vector(frame.get("ref"), 2)
    cmd = _vector(frame.get("u"), len(INPUT_NAMES))
    m = frame.get("metrics")
    metrics: dict[str, Any] = m if isinstance(m, dict) else {}

    def num(v: Any) -> float:
        return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan

    cols: dict[str, np.ndarray] = {"t": np.array([float(t)])}
    for i, s in enumerate(STATE_NAMES):
        cols[f"{s}_meas"] = meas[i : i + 1]
        if true is not None:
            cols[f"true_{s}"] = true[i : i + 1]
    scored = true if true is not None else meas
    cols["u"], cols["v"] = scored[6:7], scored[7:8]
    if ref is not None:
        cols["ref_u"], cols["ref_v"] = ref[0:1], ref[1:2]
    for i, name in enumerate(INPUT_NAMES):
        cols[name] = np.array([cmd[i] if cmd is not None else math.nan])
    for key in ("cost", "step_time_ms", *MODEL_COLUMNS):
        if key in metrics:
            cols[key] = np.array([num(metrics[key])])
    for key, col in _FRAME_TIMING_MS.items():
        if key in metrics:
            cols[col] = np.array([num(metrics[key]) / 1e3])
    skip = {"mean_error", "step", "cost", "step_time_ms", *MODEL_COLUMNS, *_FRAME_TIMING_MS}
    for key, v in metrics.items():
        if key not in skip and isinstance(v, int | float) and not isinstance(v, bool):
            cols[key] = np.array([float(v)])
    plan = None
    try:
        p = np.asarray(frame.get("plan"), dtype=float)
        if p.ndim == 2 and p.shape[1] == 2 and len(p):
            plan = p[None]
    except (TypeError, ValueError):
        pass
    exp = RecordedExperiment("live", cols, plan=plan)
    epoch_ns = log_ns - round(float(t) * 1e9)
    out = []
    mean_error = _finite(num(metrics.get("mean_error")))
    for topic, ns, msg in _experiment_messages(exp, prefix, epoch_ns, summary=False):
        if topic == f"{prefix}/metrics":
            msg["mean_error"] = mean_error  # the run's running mean, not this one frame's
        out.append((topic, ns, msg))
    return out


# --------------------------------------------------------------------------------------------- writing


@dataclass
class TopicStats:
    """What an export wrote on one topic: message count and first/last log time (ns)."""

    count: int = 0
    start_ns: int = 0
    end_ns: int = 0


class _Sink:
    """A write-only stream with tell() (all the MCAP writer needs) whose bytes are taken as they come."""

    def __init__(self, target: IO[bytes] | None = None) -> None:
        self.target = target
        self.parts: list[bytes] = []
        self.pos = 0

    def write(self, data: bytes) -> int:
        if self.target is not None:
            self.target.write(data)
        else:
            self.parts.append(bytes(data))
        self.pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        if self.target is not None:
            self.target.flush()

    def take(self) -> bytes:
        parts, self.parts = self.parts, []
        return b"".join(parts)


def _prefix(name: str) -> str:
    clean = re.sub(r"[^A-Za-z0-9_\-/.]+", "_", name).strip("/")
    return f"/{clean}" if clean else "/experiment"


def _write(
    sink: _Sink,
    experiments: Sequence[RecordedExperiment],
    epoch_ns: int,
    metadata: dict[str, str] | None,
    stats: dict[str, TopicStats],
) -> Iterator[None]:
    """Write the MCAP file to ``sink``, yielding after each experiment's chunk of messages."""
    from mcap.writer import CompressionType, Writer

    if not experiments:
        raise ExportError("experiments: nothing to export")
    if epoch_ns < 0:
        raise ExportError(f"epoch_ns: {epoch_ns} must be ≥ 0")
    writer = Writer(sink, compression=CompressionType.ZSTD)  # type: ignore[arg-type]
    writer.start(profile="", library=LIBRARY)
    schema_ids: dict[str, int] = {}
    channels: dict[str, int] = {}
    several = len(experiments) > 1
    names = [e.name for e in experiments]
    if len(set(names)) != len(names):
        raise ExportError(f"experiments: names must be unique, got {names}")

    def channel(topic: str, suffix: str) -> int:
        if topic not in channels:
            schema = TOPICS[suffix]
            if schema not in schema_ids:
                body = {"$schema": "http://json-schema.org/draft-07/schema#", **SCHEMAS[schema]}
                schema_ids[schema] = writer.register_schema(schema, "jsonschema", json.dumps(body).encode())
            channels[topic] = writer.register_channel(topic, "json", schema_ids[schema])
        return channels[topic]

    info: dict[str, str] = {"epoch_ns": str(epoch_ns), "experiments": json.dumps(names),
                            "time": "log time = epoch_ns + experiment time (s) · 1e9"}  # fmt: skip
    writer.add_metadata("softmpc", {**info, **(metadata or {})})
    for exp in experiments:
        prefix = _prefix(exp.name) if several else ""
        for topic, log_ns, msg in _experiment_messages(exp, prefix, epoch_ns):
            suffix = topic[len(prefix) :]
            cid = channel(topic, suffix)
            s = stats.setdefault(topic, TopicStats(start_ns=log_ns, end_ns=log_ns))
            writer.add_message(
                cid, log_ns, json.dumps(msg, separators=(",", ":"), allow_nan=False).encode(), log_ns, s.count
            )
            s.count += 1
            s.start_ns, s.end_ns = min(s.start_ns, log_ns), max(s.end_ns, log_ns)
        if exp.result_json:
            writer.add_attachment(epoch_ns, epoch_ns, f"{exp.name}/result.json", "application/json",
                                  exp.result_json.encode())  # fmt: skip
        yield
    writer.finish()
    yield


def write_mcap(
    experiments: Sequence[RecordedExperiment],
    out: str | Path | IO[bytes],
    *,
    epoch_ns: int = 0,
    metadata: dict[str, str] | None = None,
) -> dict[str, TopicStats]:
    """Write ``experiments`` as one MCAP file to ``out`` (a path or a binary stream); return the per-topic stats.

    epoch_ns: added to every log time (ns; 0: experiment time); metadata: extra key/values for the file's
    ``softmpc`` metadata record (e.g. the source and the wall-clock start).
    """
    stats: dict[str, TopicStats] = {}
    if isinstance(out, str | Path):
        path = Path(out)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".part")
        with tmp.open("wb") as f:
            for _ in _write(_Sink(f), experiments, epoch_ns, metadata, stats):
                pass
        tmp.replace(path)
    else:
        for _ in _write(_Sink(out), experiments, epoch_ns, metadata, stats):
            pass
    return stats


def iter_mcap(
    experiments: Sequence[RecordedExperiment],
    *,
    epoch_ns: int = 0,
    metadata: dict[str, str] | None = None,
    on_done: Callable[[dict[str, TopicStats]], None] | None = None,
) -> Iterator[bytes]:
    """The MCAP file of ``experiments`` as successive byte chunks (for a streamed download); see write_mcap."""
    sink = _Sink()
    stats: dict[str, TopicStats] = {}
    for _ in _write(sink, experiments, epoch_ns, metadata, stats):
        data = sink.take()
        if data:
            yield data
    if on_done is not None:
        on_done(stats)


@dataclass
class Export:
    """What to write for one export request: the experiments, the epoch (ns) and the file's metadata."""

    experiments: list[RecordedExperiment]
    epoch_ns: int
    metadata: dict[str, str]


def prepare_export(
    path: str | Path,
    *,
    source: str = "",
    started_at: datetime | None = None,
    wall_clock: bool = False,
    record_metrics: dict[str, Any] | None = None,
) -> Export:
    """The experiments under ``path`` (see :func:`load_experiments`) with the file's epoch and metadata.

    started_at: the run's wall-clock start (naive datetimes are UTC), recorded in the metadata; wall_clock: use
    it as the epoch (log times in Unix time) instead of 0 (log times = experiment time). source: where the
    experiments came from (e.g. ``experiment 7``), recorded in the metadata. record_metrics: the record's summary
    metrics, used for a single experiment whose directory has no ``result.json`` (a pipeline's child).
    """
    experiments = load_experiments(path)
    if record_metrics and len(experiments) == 1 and not experiments[0].metrics:
        experiments[0].metrics = dict(record_metrics)
    meta: dict[str, str] = {"source": source or str(path)}
    epoch_ns = 0
    if started_at is not None:
        aware = started_at if started_at.tzinfo is not None else started_at.replace(tzinfo=UTC)
        meta["started_at"] = aware.isoformat()
        if wall_clock:
            epoch_ns = (aware - datetime(1970, 1, 1, tzinfo=UTC)) // timedelta(microseconds=1) * 1000
    elif wall_clock:
        raise ExportError(f"{path}: the wall-clock start is unknown (export by record id to use it)")
    return Export(experiments, epoch_ns, meta)
