"""The closed-loop runner: a plant (1 kHz inside), a controller at its own rate with zero-order hold.

The controller sees only what the plant's sensors report (:meth:`Plant.measure`); the true state, where the
plant has one, is logged for evaluation only. The compute time of every controller step is measured.

Modes:
- ``"simulated"``: reproducible; the command takes effect at once (compute time recorded, not applied).
- ``"realtime"``: the previous command stays in effect for the actual compute time (rounded up to the plant's
  step), then the new one; a step whose compute time exceeds the control period is a deadline miss and the next
  measurement is taken at the next control tick after it. The loop is paced to the wall clock.

``on_frame`` receives plain dicts ``{"t", "x_meas", "x_true", "ref", "u", "plan": [[u, v], ...], "metrics"}``
(plus ``"elites"``: the next-best members' predicted (u, v) paths, when the controller has ``elite_angles(k)``) on
a background thread through a one-slot mailbox (the newest frame replaces an undelivered one): a slow or failing
consumer never blocks or breaks the loop.
"""

from __future__ import annotations

import csv
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from core.experiments.metrics import compute_metrics
from core.experiments.references import Reference
from core.hardware.safety import SafetyStop
from core.plants.base import Plant
from core.progress import ProgressCallback, ProgressTracker
from core.state import ANGLES, INPUT_NAMES, STATE_NAMES
from core.version import code_revision

log = logging.getLogger(__name__)

#: How many elite paths (after the best) a live frame carries (the live view draws up to 4).
FRAME_ELITES = 4


class Controller(Protocol):
    """What the runner needs of a controller (NEMPC satisfies it)."""

    def reset(self, x0: np.ndarray | None = None) -> None: ...

    def step(self, x_meas: np.ndarray, x_goal: np.ndarray) -> np.ndarray: ...


@dataclass
class ExperimentResult:
    """One closed-loop run, one row per control step.

    t: (N,) s; ref: (N, 2) rad; x_meas: (N, 8) measured state at t (what the controller saw); x_true: (N, 8) true
    state at t or None; u: (N, 4) kPa command computed at t; cost: (N,) best cost; plan: (N, T+1, 2) predicted
    angles of the best member; step_time_s: (N,) controller compute time; deadline_miss: (N,) bool;
    segments: (S,) reference step start times; metrics: :func:`compute_metrics` on the true angles where
    available (else measured); meta: parameters, seeds and code revision.
    """

    t: np.ndarray
    ref: np.ndarray
    x_meas: np.ndarray
    x_true: np.ndarray | None
    u: np.ndarray
    cost: np.ndarray
    plan: np.ndarray
    step_time_s: np.ndarray
    deadline_miss: np.ndarray
    segments: np.ndarray
    metrics: dict[str, float] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def q(self) -> np.ndarray:
        """(N, 2) the angles scored: true where the plant has a ground truth, else measured."""
        return (self.x_true if self.x_true is not None else self.x_meas)[:, ANGLES]

    def columns(self) -> dict[str, np.ndarray]:
        """The time series as named columns (the CSV layout)."""
        cols: dict[str, np.ndarray] = {"t": self.t, "ref_u": self.ref[:, 0], "ref_v": self.ref[:, 1]}
        cols["u"], cols["v"] = self.q[:, 0], self.q[:, 1]
        for i, n in enumerate(STATE_NAMES):
            cols[f"{n}_meas"] = self.x_meas[:, i]
        if self.x_true is not None:
            for i, n in enumerate(STATE_NAMES):
                cols[f"true_{n}"] = self.x_true[:, i]
        for i, n in enumerate(INPUT_NAMES):
            cols[n] = self.u[:, i]
        cols["cost"] = self.cost
        cols["plan_u_end"], cols["plan_v_end"] = self.plan[:, -1, 0], self.plan[:, -1, 1]
        cols["step_time_ms"] = self.step_time_s * 1e3
        cols["deadline_miss"] = self.deadline_miss.astype(float)
        return cols

    def write_csv(self, path: str | Path) -> Path:
        """Write :meth:`columns` to ``path`` (one row per control step)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        cols = self.columns()
        names = list(cols)
        data = np.column_stack([cols[n] for n in names])
        with path.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(names)
            w.writerows([[f"{v:.6g}" for v in row] for row in data])
        return path


class _Mailbox:
    """Delivers frames to ``fn`` on a daemon thread; the newest frame replaces an undelivered one."""

    def __init__(self, fn: Callable[[dict[str, Any]], None]) -> None:
        self.fn = fn
        self.cond = threading.Condition()
        self.frame: dict[str, Any] | None = None
        self.closed = False
        self.dropped = 0
        self.thread = threading.Thread(target=self._run, name="on_frame", daemon=True)
        self.thread.start()

    def put(self, frame: dict[str, Any]) -> None:
        with self.cond:
            if self.frame is not None:
                self.dropped += 1
            self.frame = frame
            self.cond.notify()

    def _run(self) -> None:
        while True:
            with self.cond:
                while self.frame is None and not self.closed:
                    self.cond.wait()
                if self.frame is None:
                    return
                frame, self.frame = self.frame, None
            try:
                self.fn(frame)
            except Exception:  # a consumer's failure must not stop the experiment
                log.exception("on_frame consumer failed")

    def close(self, timeout: float = 1.0) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify()
        self.thread.join(timeout)


def run_closed_loop(
    plant: Plant,
    controller: Controller,
    reference: Reference,
    *,
    duration_s: float | None = None,
    control_dt: float = 0.01,
    mode: Literal["simulated", "realtime"] = "simulated",
    on_frame: Callable[[dict[str, Any]], None] | None = None,
    progress: ProgressCallback | None = None,
    preview: bool = False,
    x0: np.ndarray | None = None,
    seed: int = 0,
    frame_every: int = 1,
    name: str = "experiment",
    stop: threading.Event | None = None,
) -> ExperimentResult:
    """Run ``controller`` against ``plant`` following ``reference`` and return the logged time series + metrics.

    duration_s: default the reference's duration; control_dt: control period (s), a multiple of the plant's dt;
    preview: give the controller the reference along its horizon instead of a constant goal; x0: initial state
    (plant default when None); seed: the plant's seed; stop: set it to end the run early (the result covers the
    steps done).
    """
    if mode not in ("simulated", "realtime"):
        raise ValueError(f"mode: {mode!r} is not 'simulated' or 'realtime'")
    duration = float(reference.duration if duration_s is None else duration_s)
    plant_dt = float(getattr(plant, "dt", 1e-3))
    ratio = control_dt / plant_dt
    if control_dt <= 0 or abs(ratio - round(ratio)) > 1e-6:
        raise ValueError(
            f"control_dt: {control_dt} s is not a positive multiple of the plant's dt {plant_dt} s"
        )
    cfg = getattr(controller, "config", None)
    horizon = int(getattr(cfg, "horizon", 1))
    model_dt = float(getattr(cfg, "dt", control_dt))
    n_max = math.floor(duration / control_dt + 1e-9)

    sample = plant.reset(x0, seed=seed)
    t_start = plant.t
    controller.reset(sample.x)
    u_prev = np.asarray(sample.x[:4], dtype=float).copy()
    rows_t: list[float] = []
    rows_ref: list[np.ndarray] = []
    rows_xm: list[np.ndarray] = []
    rows_xt: list[np.ndarray] = []
    rows_u: list[np.ndarray] = []
    rows_plan: list[np.ndarray] = []
    rows_cost: list[float] = []
    rows_st: list[float] = []
    rows_miss: list[bool] = []
    tracker = ProgressTracker(n_max, progress)
    report_every = max(1, n_max // 100)
    mailbox = _Mailbox(on_frame) if on_frame is not None else None
    err_sum = 0.0
    safety_stop: dict[str, Any] | None = None
    wall0 = time.perf_counter()
    k = 0
    try:
        while True:
            t = plant.t - t_start
            if t > duration - control_dt / 2 or (stop is not None and stop.is_set()):
                break
            x_meas = np.asarray(plant.measure().x, dtype=float)
            goal = reference.goal(t, horizon, model_dt, preview=preview)
            t0 = time.perf_counter()
            u = np.asarray(controller.step(x_meas, goal), dtype=float)
            compute = time.perf_counter() - t0
            truth = plant.ground_truth()
            plan = getattr(controller, "last_plan", None)
            plan_q = plan.angles if plan is not None else np.tile(x_meas[ANGLES], (horizon + 1, 1))
            ref_q = reference.angles(np.array([t]))[0]
            miss = compute > control_dt
            rows_t.append(t)
            rows_ref.append(ref_q)
            rows_xm.append(x_meas)
            if truth is not None:
                rows_xt.append(np.asarray(truth, dtype=float))
            rows_u.append(u)
            rows_plan.append(plan_q)
            rows_cost.append(float(getattr(controller, "last_cost", float("nan"))))
            rows_st.append(compute)
            rows_miss.append(bool(miss))
            q_now = (truth if truth is not None else x_meas)[ANGLES]
            err_sum += float(np.linalg.norm(ref_q - q_now))
            if mailbox is not None and k % frame_every == 0:
                frame: dict[str, Any] = {
                    "t": t,
                    "x_meas": x_meas.tolist(),
                    "x_true": None if truth is None else np.asarray(truth).tolist(),
                    "ref": ref_q.tolist(),
                    "u": u.tolist(),
                    "plan": plan_q.tolist(),
                    "metrics": {
                        "mean_error": err_sum / (k + 1),
                        "step_time_ms": compute * 1e3,
                        "step": k,
                    },
                }
                # The next-best members' predicted (u, v) paths, only for frames (one small host copy then).
                elite_angles = getattr(controller, "elite_angles", None)
                if callable(elite_angles):
                    elites = elite_angles(FRAME_ELITES)
                    if elites is not None and len(elites):
                        frame["elites"] = np.asarray(elites).tolist()
                mailbox.put(frame)
            if mode == "simulated":
                plant.step(u, control_dt)
            else:
                delay = min(math.ceil(compute / plant_dt - 1e-9) * plant_dt, 10.0)
                periods = max(1, math.ceil(delay / control_dt - 1e-9)) if delay > 0 else 1
                if delay > 0:
                    plant.step(u_prev, min(delay, periods * control_dt))
                rest = periods * control_dt - delay
                if rest > plant_dt / 2:
                    plant.step(u, rest)
                lag = wall0 + (plant.t - t_start) - time.perf_counter()
                if lag > 0:
                    time.sleep(lag)
            plant.drain_samples()  # the runner logs at the control rate; keep the plant's buffer bounded
            u_prev = u
            k += 1
            if k % report_every == 0:
                tracker.update(k, f"{name}: t = {t:.1f} s", mean_error=err_sum / k)
    except SafetyStop as exc:  # a hardware plant's safety layer stopped the run: keep every row recorded
        safety_stop = exc.event.to_dict()
    finally:
        if mailbox is not None:
            mailbox.close()
    tracker.update(n_max, f"{name}: done")

    n = len(rows_t)
    t_arr = np.array(rows_t)
    x_true = np.array(rows_xt) if rows_xt and len(rows_xt) == n else None
    result = ExperimentResult(
        t=t_arr,
        ref=np.array(rows_ref).reshape(n, 2),
        x_meas=np.array(rows_xm).reshape(n, 8),
        x_true=x_true,
        u=np.array(rows_u).reshape(n, 4),
        cost=np.array(rows_cost),
        plan=np.array(rows_plan).reshape(n, horizon + 1, 2),
        step_time_s=np.array(rows_st),
        deadline_miss=np.array(rows_miss, dtype=bool),
        segments=reference.segments(),
    )
    result.metrics = compute_metrics(
        t_arr,
        result.ref,
        result.q,
        segments=result.segments,
        step_time_s=result.step_time_s,
        control_dt=control_dt,
    )
    if mode == "realtime":
        result.metrics["deadline_misses"] = float(result.deadline_miss.sum())
    cfg_dump = cfg.model_dump() if cfg is not None and hasattr(cfg, "model_dump") else None
    result.meta = {
        "name": name,
        "mode": mode,
        "control_dt": control_dt,
        "duration_s": duration,
        "preview": preview,
        "plant_seed": seed,
        "plant": plant.describe(),
        "controller": cfg_dump,
        "reference": reference.describe(),
        "scored_on": "true" if x_true is not None else "measured",
        "frames_dropped": mailbox.dropped if mailbox is not None else 0,
        "wall_s": time.perf_counter() - wall0,
        "code_revision": code_revision(),
    }
    if safety_stop is not None:
        result.meta["safety_stop"] = safety_stop
    link_metrics = getattr(plant, "link_metrics", None)  # a hardware plant: latency and deadline statistics
    if callable(link_metrics):
        result.metrics.update(link_metrics())
    return result
