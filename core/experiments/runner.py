"""The closed-loop runner: a plant (1 kHz inside), a controller at its own rate with zero-order hold.

The controller sees only what the plant's sensors report (:meth:`Plant.measure`); the true state, where the
plant has one, is logged for evaluation only. The compute time of every controller step is measured.

Modes:
- ``"simulated"``: reproducible; the command takes effect at once (compute time recorded, not applied).
- ``"realtime"``, ``planning="sync"`` (the paper's: one controller step per control step):
  * a plant that advances by itself (a robot: :class:`~core.hardware.plant.HardwarePlant`, or a simulated plant in
    a :class:`~core.hardware.realtime.WallClockPlant`): at each control tick (an absolute grid, ``control_dt``
    apart) the newest state is read, the controller computes, the command leaves at once; the next step is the
    first tick after the send (a late step skips ticks, it never bursts);
  * any other plant (stepped by the runner): the previous command stays in effect for the actual compute time
    (rounded up to the plant's step), then the new one, up to the next control tick after it; paced to the wall
    clock.
- ``"realtime"``, ``planning="async"`` (MuJoCo MPC's): a planner thread runs controller steps back to back on the
  newest state and publishes a time-stamped plan; the actuation loop, on its own tick grid, sends the plan's input
  for *now* (its time axis shifted by its age), never waits for the planner, and stops the run (``plan_stale``)
  holding the last input when the newest plan is older than ``max_plan_age_s``. A plant that does not advance by
  itself is wrapped in a :class:`~core.hardware.realtime.WallClockPlant`.

Timing, one definition each (docs/realtime.md), per row: ``state_seq`` (the state the applied plan was computed
from), ``latency_s`` (that state's arrival → the command's send), ``plan_age_s`` (tick → that state's arrival,
read at the tick), ``deadline_miss`` (the command left later than ``tick + deadline_slack_s``), and in the
asynchronous loop ``plan_lead_s`` (its delay compensation, when on: the plan was computed from the state
predicted at the tick it aimed at); summarised in the metrics (``deadline_misses``, ``ticks_skipped``,
``latency_*_ms``, ``plan_age_*_ms``, ``jitter_*_ms``, ``plan_lead_*_ms``).

``on_frame`` receives plain dicts ``{"t", "x_meas", "x_true", "ref", "u", "plan": [[u, v], ...], "metrics"}``
(plus ``"elites"``: the next-best members' predicted (u, v) paths, when the controller has ``elite_angles(k)``) on
a background thread through a one-slot mailbox (the newest frame replaces an undelivered one): a slow or failing
consumer never blocks or breaks the loop.
"""

from __future__ import annotations

import csv
import gc
import logging
import math
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from core.experiments.control import RunControl
from core.experiments.metrics import compute_metrics
from core.experiments.model_error import latest_model_errors, model_errors
from core.experiments.references import Reference
from core.hardware.plant_process import ProcessClockPlant
from core.hardware.realtime import Measurement, RealtimePlant, WallClockPlant, is_realtime
from core.hardware.safety import SafetyEvent, SafetyStop
from core.parallel import flush_denormals, with_denormals_flushed
from core.plants.base import Plant
from core.progress import ProgressCallback, ProgressTracker
from core.state import ANGLES, INPUT_NAMES, STATE_NAMES
from core.version import code_revision

log = logging.getLogger(__name__)
#: The interpreter's thread switch interval during a real-time run (s; CPython's default is 5 ms): the actuation
#: tick and a wall-clock plant's thread wait at most this long for the GIL while another thread runs Python.
REALTIME_SWITCH_S = 5e-4

#: Real-time runs in this process that hold the interpreter's heap frozen (:func:`_heap_frozen`), and its lock.
_FROZEN = {"runs": 0}
_FROZEN_LOCK = threading.Lock()


@contextmanager
def _heap_frozen() -> Iterator[None]:
    """A real-time run's loop: every object alive when it starts moved out of the cyclic garbage collector's reach
    (``gc.freeze()``; unfrozen, and so collectable again, when the last such run in the process ends). A full
    collection walks every tracked object while holding the GIL: 144–280 ms with the datasets, models and earlier
    runs an adaptation experiment holds (measured 25 Dec 2026, ``gc.callbacks``), which stopped an asynchronous run
    on a stale plan (bound 100 ms). Objects made during the run are collected as before. No collection first: it
    would be that pause again, at the run's start (a first version did: real-time tests then started late)."""
    with _FROZEN_LOCK:
        if _FROZEN["runs"] == 0:
            gc.freeze()
        _FROZEN["runs"] += 1
    try:
        yield
    finally:
        with _FROZEN_LOCK:
            _FROZEN["runs"] -= 1
            if _FROZEN["runs"] == 0:
                gc.unfreeze()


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
    angles of the best member; step_time_s: (N,) controller compute time (of the plan applied); deadline_miss:
    (N,) bool; segments: (S,) reference step start times; metrics: :func:`compute_metrics` on the true angles
    where available (else measured) plus the timing summary; meta: parameters, seeds and code revision.
    state_seq: (N,) int, the state the applied plan was computed from (the row index in simulated mode);
    latency_s: (N,) s from that state's arrival to the command's send (0 in simulated mode); plan_age_s: (N,) s
    from that state's arrival to the tick (0 in simulated mode); send_lag_s: (N,) s from the tick to the send;
    plan_lead_s: (N,) s, the asynchronous loop's delay compensation of the applied plan (computed from the state
    predicted that long after the measured one; None in the other loops).
    The timing arrays are None only for results built elsewhere without them. settings_version / model_version:
    (N,) int, the planner settings and the model the row's plan was computed with (0: as the run started, raised
    by each change through a :class:`~core.experiments.control.RunControl`); planner: (N,) str, its kind.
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
    state_seq: np.ndarray | None = None
    latency_s: np.ndarray | None = None
    plan_age_s: np.ndarray | None = None
    send_lag_s: np.ndarray | None = None
    settings_version: np.ndarray | None = None
    model_version: np.ndarray | None = None
    planner: np.ndarray | None = None
    plan_lead_s: np.ndarray | None = None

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
        if self.state_seq is not None:
            cols["state_seq"] = self.state_seq.astype(float)
        if self.latency_s is not None:
            cols["latency_s"] = self.latency_s
        if self.plan_age_s is not None:
            cols["plan_age_s"] = self.plan_age_s
        if self.send_lag_s is not None:
            cols["send_lag_s"] = self.send_lag_s
        if self.plan_lead_s is not None:
            cols["plan_lead_s"] = self.plan_lead_s
        if self.settings_version is not None:
            cols["settings_version"] = self.settings_version.astype(float)
        if self.model_version is not None:
            cols["model_version"] = self.model_version.astype(float)
        if self.planner is not None:
            cols["planner"] = self.planner.astype(str)
        cols["model_error_1"], cols["model_error_h"] = model_errors(
            self.plan, self.x_meas, self.meta.get("model_every")
        )
        return cols

    def write_csv(self, path: str | Path) -> Path:
        """Write :meth:`columns` to ``path`` (one row per control step)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        cols = self.columns()
        names = list(cols)
        data = [cols[n].tolist() for n in names]
        with path.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(names)
            exact = {"state_seq", "settings_version", "model_version"}  # sequence numbers stay exact
            fmt = ["s" if cols[n].dtype.kind in "US" else (".0f" if n in exact else ".6g") for n in names]
            w.writerows(
                [[format(v, f) for v, f in zip(row, fmt, strict=True)] for row in zip(*data, strict=True)]
            )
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


@dataclass(frozen=True)
class TimedPlan:
    """A plan as the asynchronous planner publishes it (docs/realtime.md).

    state_seq / t_state / t_recv: the state it was computed from (seq, plant time s, arrival monotonic s);
    u: (T, 4) kPa, u[i] held over [lead_s + i·dt, lead_s + (i+1)·dt) after the state's arrival; angles: (T+1, 2)
    predicted rad from lead_s on; cost: its cost; compute_s: the controller step's wall time; t_published:
    monotonic s; generation: 1, 2, ...; versions: (settings_version, model_version, planner) it was computed with;
    lead_s: the delay compensation (s): the plan was computed from the state predicted lead_s after the measured
    one (0: from the measured state).
    """

    state_seq: int
    t_state: float
    t_recv: float
    u: np.ndarray
    dt: float
    angles: np.ndarray
    cost: float
    compute_s: float
    t_published: float
    generation: int
    elites: np.ndarray | None = None
    versions: tuple[int, int, str] = (0, 0, "")
    lead_s: float = 0.0

    def input_at(self, now: float) -> np.ndarray:
        """The plan's input for monotonic time ``now``: its time axis starts ``lead_s`` after the state's arrival
        (its first input before that, the last one past its end)."""
        i = math.floor(max(now - self.t_recv - self.lead_s, 0.0) / self.dt + 1e-9)
        return self.u[min(i, len(self.u) - 1)]


class _Log:
    """The rows of one run (one per control step / actuation tick); ``sinks`` get each row (t, x_meas, u, truth)."""

    def __init__(self, sinks: list[Any] | None = None) -> None:
        self.sinks = list(sinks or [])
        self.t: list[float] = []
        self.ref: list[np.ndarray] = []
        self.xm: list[np.ndarray] = []
        self.xt: list[np.ndarray] = []
        self.u: list[np.ndarray] = []
        self.plan: list[np.ndarray] = []
        self.cost: list[float] = []
        self.st: list[float] = []
        self.miss: list[bool] = []
        self.seq: list[int] = []
        self.latency: list[float] = []
        self.age: list[float] = []
        self.lag: list[float] = []
        self.lead: list[float] = []
        self.ver: list[tuple[int, int, str]] = []
        self.err_sum = 0.0
        self.n_miss = 0

    def add(
        self,
        *,
        t: float,
        ref: np.ndarray,
        x_meas: np.ndarray,
        truth: np.ndarray | None,
        u: np.ndarray,
        plan: np.ndarray,
        cost: float,
        compute: float,
        miss: bool,
        state_seq: int,
        latency: float,
        age: float,
        lag: float,
        versions: tuple[int, int, str] = (0, 0, ""),
        lead: float = 0.0,
    ) -> None:
        self.t.append(t)
        self.ref.append(ref)
        self.xm.append(x_meas)
        if truth is not None:
            self.xt.append(np.asarray(truth, dtype=float))
        self.u.append(np.asarray(u, dtype=float))
        self.plan.append(plan)
        self.cost.append(cost)
        self.st.append(compute)
        self.miss.append(bool(miss))
        self.n_miss += int(bool(miss))
        self.seq.append(int(state_seq))
        self.latency.append(latency)
        self.age.append(age)
        self.lag.append(lag)
        self.lead.append(lead)
        self.ver.append(versions)
        q_now = (truth if truth is not None else x_meas)[ANGLES]
        self.err_sum += float(np.linalg.norm(ref - q_now))
        for sink in self.sinks:
            sink(t, x_meas, u, truth)

    def __len__(self) -> int:
        return len(self.t)


def _plan_of(controller: Controller, u: np.ndarray, x: np.ndarray, horizon: int, dt: float) -> tuple:
    """(u (T, 4), angles (T+1, 2), cost) of the controller's last step (a held input where it has no plan)."""
    plan = getattr(controller, "last_plan", None)
    cost = float(getattr(controller, "last_cost", float("nan")))
    if plan is not None:
        return np.asarray(plan.u, dtype=float), np.asarray(plan.angles, dtype=float), cost
    return np.asarray(u, dtype=float).reshape(1, 4), np.tile(x[ANGLES], (horizon + 1, 1)), cost


def _marker(controller: Controller) -> Callable[[int, float], None] | None:
    fn = getattr(controller, "mark", None)
    return fn if callable(fn) else None


def _versions(controller: Controller) -> tuple[int, int, str]:
    """(settings_version, model_version, planner) the controller's last step ran with."""
    v = getattr(controller, "step_versions", None)
    if v is not None:
        return v  # type: ignore[no-any-return]
    return (
        0,
        0,
        str(getattr(getattr(controller, "config", None), "planner", type(controller).__name__.lower())),
    )


#: The asynchronous loop's clock starts with a plan of this generation or later (the ones before are the warm-up),
#: and only once this many generations in a row each took at most WARMUP_AGE_SHARE of the stale-plan bound.
WARMUP_GENERATIONS = 3
#: The share of the stale-plan bound a warm generation may take, from taking its state to publishing its plan. The
#: first generations of a model are slow and uneven (oneDNN primitives, a kernel timed, a worker thread's first
#: products: 50–160 ms against 16–25 ms warm for the quick preset's combined model on 2 threads); a clock started on
#: one plan just under the bound stopped at its first tick when the next generation was slow again.
WARMUP_AGE_SHARE = 0.5


class _Planner:
    """The asynchronous planner: controller steps back to back on the newest state, each publishing a plan."""

    def __init__(
        self,
        plant: RealtimePlant,
        controller: Controller,
        reference: Reference,
        *,
        t_start: float,
        horizon: int,
        model_dt: float,
        preview: bool,
        stop: threading.Event,
        control_dt: float,
        compensate: bool = False,
    ) -> None:
        self.plant, self.controller, self.reference = plant, controller, reference
        self.t_start, self.horizon, self.model_dt, self.preview = t_start, horizon, model_dt, preview
        self.stop = stop
        self.control_dt = control_dt
        fn_predict = getattr(controller, "predict_ahead", None)
        #: delay compensation (docs/realtime.md): plan from the state predicted at the plan's first tick
        self.predict: Callable[[np.ndarray, np.ndarray, float], np.ndarray | None] | None = (
            fn_predict if compensate and callable(fn_predict) else None
        )
        #: the actuation loop's tick grid origin (monotonic s), set when its clock starts
        self.tick0: float | None = None
        #: the last generations' wall time from taking the state to publishing its plan (s)
        self._gen_s: deque[float] = deque(maxlen=9)
        self.plan: TimedPlan | None = (
            None  # one reference, swapped whole: the actuation loop reads it lock-free
        )
        #: set at each publication (and when the thread ends); the start waits on it (cleared before each check)
        self.published = threading.Event()
        self.error: BaseException | None = None
        self.generations = 0
        self.want_elites = False
        fn = getattr(controller, "set_warm_start_shift", None)
        #: warm start by the time that actually passed (s), where the controller can (every sampling planner)
        self.set_shift: Callable[[float], None] | None = fn if callable(fn) else None
        self.thread = threading.Thread(target=self._run, name="planner", daemon=True)

    def warm(self, bound_s: float) -> bool:
        """Whether the last :data:`WARMUP_GENERATIONS` generations each took at most ``bound_s`` (s) from taking
        their state to publishing their plan."""
        last = list(self._gen_s)[-WARMUP_GENERATIONS:]
        return len(last) == WARMUP_GENERATIONS and max(last) <= bound_s

    def _elites(self) -> np.ndarray | None:
        # gathered here, on the planner's thread, only while frames are wanted: the actuation loop does no tensor work
        fn = getattr(self.controller, "elite_angles", None)
        if not self.want_elites or not callable(fn):
            return None
        e = fn(FRAME_ELITES)
        return None if e is None or not len(e) else np.asarray(e, dtype=float)

    def _lead(self, m: Measurement, now: float, prev: TimedPlan | None) -> tuple[float, np.ndarray]:
        """(lead s, the state to plan from): the measured state, or — with delay compensation, once the actuation
        clock runs — the state predicted at the first tick after this generation's expected publication (now +
        the median of the last generations), under the inputs the actuation loop applies until then."""
        tick0 = self.tick0
        if self.predict is None or prev is None or not self._gen_s or tick0 is None:
            return 0.0, m.x  # (before the actuation clock starts there is no tick to aim at)
        t_pub = now + float(np.median(self._gen_s))
        dt_c = self.control_dt
        first = tick0 + math.ceil((t_pub - tick0) / dt_c - 1e-9) * dt_c
        lead = max(first - m.t_recv, 0.0)
        n = max(1, math.ceil(lead / self.model_dt - 1e-9))
        u = np.stack([prev.input_at(m.t_recv + i * self.model_dt) for i in range(n)])
        x = self.predict(m.x, u, lead)
        return (0.0, m.x) if x is None else (lead, x)

    def _run(self) -> None:
        last: Measurement | None = None
        last_lead = 0.0
        flush_denormals()  # inherited from the thread that started this one; set again for a caller's own thread
        try:
            while not self.stop.is_set():
                m = self.plant.latest() if last is None else self.plant.wait_newer(last.seq, 0.1)
                if m is None:
                    continue
                picked = time.monotonic()
                lead, x_plan = self._lead(m, picked, self.plan)
                if last is not None and self.set_shift is not None:
                    # warm start: shift by the time that actually passed between the two plans' starts
                    self.set_shift(m.t + lead - last.t - last_lead)
                goal = self.reference.goal(
                    m.t + lead - self.t_start, self.horizon, self.model_dt, preview=self.preview
                )
                mark = getattr(self.controller, "mark", None)
                if callable(mark):
                    mark(-1, m.t - self.t_start)
                t0 = time.perf_counter()
                u = np.asarray(self.controller.step(x_plan, goal), dtype=float)
                compute = time.perf_counter() - t0
                pu, angles, cost = _plan_of(self.controller, u, x_plan, self.horizon, self.model_dt)
                self.generations += 1
                self.plan = TimedPlan(
                    m.seq,
                    m.t,
                    m.t_recv,
                    pu,
                    self.model_dt,
                    angles,
                    cost,
                    compute,
                    time.monotonic(),
                    self.generations,
                    self._elites(),
                    _versions(self.controller),
                    lead,
                )
                self._gen_s.append(time.monotonic() - picked)
                self.published.set()
                last, last_lead = m, lead
        except SafetyStop:
            pass  # the actuation loop sees the stop on its next send
        except BaseException as exc:  # surfaced by the actuation loop
            self.error = exc
        finally:
            self.published.set()


def _sleep_until(deadline: float) -> None:
    left = deadline - time.monotonic()
    if left > 0:
        time.sleep(left)


@with_denormals_flushed  # the controller steps on this thread (sync) or one it starts (async): core.parallel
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
    planning: Literal["sync", "async"] = "sync",
    wall_clock: bool | None = None,
    max_plan_age_s: float | None = None,
    deadline_slack_s: float | None = None,
    first_plan_timeout_s: float = 30.0,
    control: RunControl | None = None,
    plant_process: bool = False,
    delay_compensation: bool = False,
) -> ExperimentResult:
    """Run ``controller`` against ``plant`` following ``reference`` and return the logged time series + metrics.

    duration_s: default the reference's duration; control_dt: control period (s), a multiple of the plant's dt;
    preview: give the controller the reference along its horizon instead of a constant goal; x0: initial state
    (plant default when None); seed: the plant's seed; stop: set it to end the run early (the result covers the
    steps done). Real-time only (see the module doc): planning: ``"sync"`` or ``"async"``; wall_clock: step a
    simulated plant in wall-clock time (a :class:`WallClockPlant`; default: only for ``"async"``);
    max_plan_age_s: the asynchronous loop's stale-plan bound (default: the plan's horizon T·dt, at least five
    control periods); deadline_slack_s: a command leaving later than its tick + this is a deadline miss (default:
    one control period); first_plan_timeout_s: how long the asynchronous loop waits for the first plan (the
    warm-up) before it starts its clock. control: the run's :class:`~core.experiments.control.RunControl` (pause
    and real-time factor of a simulated run; its applied changes become ``meta["events"]``); planner changes
    reach the steps through the controller it wrapped. plant_process: a simulated plant in wall-clock time
    steps in its own process (:class:`~core.hardware.plant_process.ProcessClockPlant`: no interpreter lock
    shared with the planner) instead of on a thread of this one. delay_compensation: the asynchronous planner
    plans from the state its model predicts at the tick its plan is first applied (docs/realtime.md; default
    False: from the measured state, the better on the rig, whose measured velocities are noisy).
    """
    if mode not in ("simulated", "realtime"):
        raise ValueError(f"mode: {mode!r} is not 'simulated' or 'realtime'")
    if planning not in ("sync", "async"):
        raise ValueError(f"planning: {planning!r} is not 'sync' or 'async'")
    if planning == "async" and mode != "realtime":
        raise ValueError("planning: 'async' needs mode='realtime' (a planner thread races the wall clock)")
    for key, val in (("max_plan_age_s", max_plan_age_s), ("deadline_slack_s", deadline_slack_s)):
        if val is not None and not (math.isfinite(val) and val > 0):
            raise ValueError(f"{key}: {val!r} is not a positive number of seconds")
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
    slack = float(control_dt if deadline_slack_s is None else deadline_slack_s)
    max_age = float(max(horizon * model_dt, 5 * control_dt) if max_plan_age_s is None else max_plan_age_s)
    n_max = math.floor(duration / control_dt + 1e-9)

    wrapped: WallClockPlant | ProcessClockPlant | None = None
    runner_plant: Plant = plant
    if (
        mode == "realtime"
        and not is_realtime(plant)
        and (wall_clock or plant_process or (wall_clock is None and planning == "async"))
    ):
        wrapped = ProcessClockPlant(plant) if plant_process else WallClockPlant(plant)
        runner_plant = wrapped
    loop = "simulated" if mode == "simulated" else ("wall" if is_realtime(runner_plant) else "stepped")

    sample = runner_plant.reset(x0, seed=seed)
    t_start = runner_plant.t
    controller.reset(sample.x)
    log_rows = _Log(control.row_sinks if control is not None else None)
    tracker = ProgressTracker(n_max, progress)
    report_every = max(1, n_max // 100)
    mailbox = _Mailbox(on_frame) if on_frame is not None else None
    safety_stop: dict[str, Any] | None = None
    timing: dict[str, float] = {}
    wall0 = time.perf_counter()

    def frame(
        k: int,
        t: float,
        x_meas: np.ndarray,
        truth: np.ndarray | None,
        u: np.ndarray,
        plan_q: np.ndarray,
        compute: float,
        extra: dict[str, float],
        elites: np.ndarray | None = None,
    ) -> None:
        if mailbox is None or k % frame_every != 0:
            return
        fr: dict[str, Any] = {
            "t": t,
            "x_meas": x_meas.tolist(),
            "x_true": None if truth is None else np.asarray(truth).tolist(),
            "ref": log_rows.ref[-1].tolist(),
            "u": np.asarray(u).tolist(),
            "plan": plan_q.tolist(),
            "metrics": {
                "mean_error": log_rows.err_sum / len(log_rows),
                "step_time_ms": compute * 1e3,
                "step": k,
                **latest_model_errors(log_rows.plan, log_rows.xm, round(model_dt / control_dt)),
                "model_version": _versions(controller)[1],
                # the applied plan's predicted cost, the plan age and the deadline misses so far (the
                # dashboard's live planner-timing plot, docs/live-view.md); the loops' own figures override
                "cost": log_rows.cost[-1] if log_rows.cost else math.nan,
                "plan_age_ms": log_rows.age[-1] * 1e3 if log_rows.age else math.nan,
                "deadline_misses": float(log_rows.n_miss),
                "control_dt_ms": control_dt * 1e3,
                **extra,
            },
        }
        # which settings produced this frame (RunControl's version and the planner kind)
        fr["metrics"]["settings_version"], _, fr["metrics"]["planner"] = _versions(controller)
        # The next-best members' predicted (u, v) paths, only for frames (one small host copy then); the
        # asynchronous planner gathers them on its own thread and passes them in.
        if elites is None and planning == "sync":
            elite_angles = getattr(controller, "elite_angles", None)
            if callable(elite_angles):
                elites = elite_angles(FRAME_ELITES)
        if elites is not None and len(elites):
            fr["elites"] = np.asarray(elites).tolist()
        mailbox.put(fr)

    def report(k: int, t: float) -> None:
        if k % report_every == 0:
            tracker.update(k, f"{name}: t = {t:.1f} s", mean_error=log_rows.err_sum / max(k, 1))

    switch_s = sys.getswitchinterval()
    frozen = ExitStack()
    if mode == "realtime":  # a thread waiting for the GIL (the tick, the plant's clock) gets it within 0.5 ms
        sys.setswitchinterval(min(switch_s, REALTIME_SWITCH_S))
        frozen.enter_context(_heap_frozen())  # no full garbage collection over the heap alive at the start
    try:
        if loop == "wall":
            assert is_realtime(runner_plant)
            rt: RealtimePlant = runner_plant  # type: ignore[assignment]
            if planning == "sync":
                _sync_wall_loop(
                    rt,
                    controller,
                    reference,
                    log_rows,
                    t_start=t_start,
                    duration=duration,
                    control_dt=control_dt,
                    horizon=horizon,
                    model_dt=model_dt,
                    preview=preview,
                    slack=slack,
                    stop=stop,
                    frame=frame,
                    report=report,
                    timing=timing,
                )
            else:
                _async_wall_loop(
                    rt,
                    controller,
                    reference,
                    log_rows,
                    t_start=t_start,
                    duration=duration,
                    control_dt=control_dt,
                    horizon=horizon,
                    model_dt=model_dt,
                    preview=preview,
                    slack=slack,
                    max_age=max_age,
                    compensate=delay_compensation,
                    first_timeout=first_plan_timeout_s,
                    stop=stop,
                    want_elites=mailbox is not None,
                    frame=frame,
                    report=report,
                    timing=timing,
                )
        else:
            timing = _stepped_loop(
                runner_plant,
                controller,
                reference,
                log_rows,
                t_start=t_start,
                duration=duration,
                control_dt=control_dt,
                plant_dt=plant_dt,
                horizon=horizon,
                model_dt=model_dt,
                preview=preview,
                realtime=loop == "stepped",
                stop=stop,
                frame=frame,
                report=report,
                wall0=wall0,
                u0=np.asarray(sample.x[:4], dtype=float).copy(),
                control=control,
            )
    except SafetyStop as exc:  # a hardware plant's safety layer (or the stale-plan bound) stopped the run
        safety_stop = exc.event.to_dict()
    finally:
        sys.setswitchinterval(switch_s)
        frozen.close()
        if mailbox is not None:
            mailbox.close()
        if wrapped is not None:
            wrapped.stop_clock()
    tracker.update(n_max, f"{name}: done")
    result = _result(log_rows, reference, horizon, control_dt, mode)
    if mode == "realtime" and planning == "async":
        result.plan_lead_s = np.array(log_rows.lead, dtype=float)
    events = _events(control, result)
    if mode == "realtime":
        result.metrics["deadline_misses"] = float(result.deadline_miss.sum())
        result.metrics.update(_timing_metrics(result, loop, timing))
    cfg_dump = cfg.model_dump() if cfg is not None and hasattr(cfg, "model_dump") else None
    result.meta = {
        "name": name,
        "mode": mode,
        "planning": planning if mode == "realtime" else "sync",
        "clock": {"simulated": "plant", "stepped": "plant, paced to the wall clock", "wall": "wall"}[loop],
        "control_dt": control_dt,
        "model_every": round(model_dt / control_dt),
        "duration_s": duration,
        "preview": preview,
        "plant_seed": seed,
        "plant": runner_plant.describe(),
        "controller": cfg_dump,
        "reference": reference.describe(),
        "scored_on": "true" if result.x_true is not None else "measured",
        "frames_dropped": mailbox.dropped if mailbox is not None else 0,
        "wall_s": time.perf_counter() - wall0,
        "code_revision": code_revision(),
    }
    # the model the planner rolled out (a fused path, and its products' kernel where chosen)
    rollout = getattr(controller, "rollout_model", None)
    if rollout is not None:
        result.meta["rollout_model"] = {
            "kind": type(rollout).__name__,
            "kernel": getattr(rollout, "kernel_chosen", None),
        }
    if mode == "realtime":
        result.meta["deadline_slack_s"] = slack
        result.meta["gil_switch_interval_s"] = min(switch_s, REALTIME_SWITCH_S)
        if planning == "async":
            result.meta["max_plan_age_s"] = max_age
            result.meta["delay_compensation"] = bool(delay_compensation)
    if safety_stop is not None:
        result.meta["safety_stop"] = safety_stop
    if control is not None:
        result.meta["events"] = events
        result.meta["controller_final"] = (
            control.config.model_dump(mode="json") if control.config is not None else None
        )
    if wrapped is not None:
        result.meta["wall_clock"] = wrapped.stats()
    link_metrics = getattr(plant, "link_metrics", None)  # a hardware plant: latency and deadline statistics
    if callable(link_metrics):
        result.metrics.update(link_metrics())
    return result


def _stepped_loop(
    plant: Plant,
    controller: Controller,
    reference: Reference,
    rows: _Log,
    *,
    t_start: float,
    duration: float,
    control_dt: float,
    plant_dt: float,
    horizon: int,
    model_dt: float,
    preview: bool,
    realtime: bool,
    stop: threading.Event | None,
    frame: Callable[..., None],
    report: Callable[[int, float], None],
    wall0: float,
    u0: np.ndarray,
    control: RunControl | None = None,
) -> dict[str, float]:
    """The runner steps the plant: simulated time, or paced to the wall clock with the compute delay applied.

    control (simulated time only): pause between steps, and pace plant time to its real-time factor."""
    mark = _marker(controller)
    u_prev = u0
    k = skipped = 0
    pace_wall = pace_t = (
        0.0  # the real-time factor's anchor: (wall, plant time) when it was last set or resumed
    )
    pace_rtf: float | None = None
    while True:
        t = plant.t - t_start
        if t > duration - control_dt / 2 or (stop is not None and stop.is_set()):
            break
        if control is not None and not realtime:
            if control.wait_running(stop) > 0 or control.realtime_factor != pace_rtf:
                pace_wall, pace_t, pace_rtf = time.perf_counter(), t, control.realtime_factor
            if stop is not None and stop.is_set():
                break
            if pace_rtf is not None:
                ahead = pace_wall + (t - pace_t) / pace_rtf - time.perf_counter()
                if ahead > 0:
                    time.sleep(ahead)
        if control is not None and control.fork_sinks and not realtime:
            _fork(control, plant, controller, reference, k, t, t_start, control_dt, horizon, model_dt, preview,
                  duration)  # fmt: skip
        x_meas = np.asarray(plant.measure().x, dtype=float)
        goal = reference.goal(t, horizon, model_dt, preview=preview)
        if mark is not None:
            mark(k, t)
        t0 = time.perf_counter()
        u = np.asarray(controller.step(x_meas, goal), dtype=float)
        compute = time.perf_counter() - t0
        truth = plant.ground_truth()
        _pu, plan_q, cost = _plan_of(controller, u, x_meas, horizon, model_dt)
        delay = min(math.ceil(compute / plant_dt - 1e-9) * plant_dt, 10.0) if realtime else 0.0
        rows.add(
            t=t,
            ref=reference.angles(np.array([t]))[0],
            x_meas=x_meas,
            truth=truth,
            u=u,
            plan=plan_q,
            cost=cost,
            compute=compute,
            miss=compute > control_dt,
            state_seq=k,
            latency=delay,
            age=delay,
            lag=delay,
            versions=_versions(controller),
        )
        frame(k, t, x_meas, truth, u, plan_q, compute, {})
        if not realtime:
            plant.step(u, control_dt)
        else:
            periods = max(1, math.ceil(delay / control_dt - 1e-9)) if delay > 0 else 1
            skipped += periods - 1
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
        report(k, t)
    return {"ticks": float(k + skipped), "ticks_skipped": float(skipped)} if realtime else {}


def _fork(
    control: RunControl,
    plant: Plant,
    controller: Controller,
    reference: Reference,
    k: int,
    t: float,
    t_start: float,
    control_dt: float,
    horizon: int,
    model_dt: float,
    preview: bool,
    duration: float,
) -> None:
    """Hand the fork sinks a :class:`~core.experiments.control.ForkPoint` if this step applies a model swap."""
    pending = control.pending_model()
    if pending is None:
        return
    import copy

    from core.experiments.control import ForkPoint

    planner = getattr(controller, "planner", controller)
    point = ForkPoint(plant=copy.deepcopy(plant), planner=copy.deepcopy(planner), model=pending[0],
                      version=pending[1], k=k, t=t, reference=reference, control_dt=control_dt, horizon=horizon,
                      model_dt=model_dt, preview=preview, t_start=t_start,
                      duration=duration)  # fmt: skip
    for sink in control.fork_sinks:
        sink(point)


def _sync_wall_loop(
    plant: RealtimePlant,
    controller: Controller,
    reference: Reference,
    rows: _Log,
    *,
    t_start: float,
    duration: float,
    control_dt: float,
    horizon: int,
    model_dt: float,
    preview: bool,
    slack: float,
    stop: threading.Event | None,
    frame: Callable[..., None],
    report: Callable[[int, float], None],
    timing: dict[str, float],
) -> None:
    """One controller step per control tick on a plant in wall-clock time; a late step skips ticks."""
    mark = _marker(controller)
    tick0 = time.monotonic()
    k = tick = 0
    skipped = 0
    try:
        while True:
            t_tick = tick0 + tick * control_dt
            _sleep_until(t_tick)
            m = plant.latest()
            t = m.t - t_start
            if t > duration - control_dt / 2 or (stop is not None and stop.is_set()):
                break
            goal = reference.goal(t, horizon, model_dt, preview=preview)
            if mark is not None:
                mark(k, t)
            t0 = time.perf_counter()
            u = np.asarray(controller.step(m.x, goal), dtype=float)
            compute = time.perf_counter() - t0
            sent = plant.actuate(u, state_seq=m.seq, hold_s=control_dt, deadline=t_tick + slack)
            _pu, plan_q, cost = _plan_of(controller, u, m.x, horizon, model_dt)
            latency = sent.t_send - m.t_recv
            rows.add(
                t=t,
                ref=reference.angles(np.array([t]))[0],
                x_meas=m.x,
                truth=m.truth,
                u=sent.u,
                plan=plan_q,
                cost=cost,
                compute=compute,
                miss=sent.t_send > t_tick + slack,
                state_seq=m.seq,
                latency=latency,
                age=latency,  # the plan is used the moment it is made
                lag=sent.t_send - t_tick,
                versions=_versions(controller),
            )
            frame(k, t, m.x, m.truth, sent.u, plan_q, compute,
                  {"plan_age_ms": latency * 1e3, "latency_ms": latency * 1e3, "deadline_misses": float(rows.n_miss)})  # fmt: skip
            nxt = max(tick + 1, math.ceil((sent.t_send - tick0) / control_dt - 1e-9))
            skipped += nxt - tick - 1
            tick = nxt
            k += 1
            report(k, t)
    finally:  # also when a stop ends the run: rows + skipped = the tick it ended on
        timing.update(ticks=float(tick), ticks_skipped=float(skipped))


def _async_wall_loop(
    plant: RealtimePlant,
    controller: Controller,
    reference: Reference,
    rows: _Log,
    *,
    t_start: float,
    duration: float,
    control_dt: float,
    horizon: int,
    model_dt: float,
    preview: bool,
    slack: float,
    max_age: float,
    compensate: bool,
    first_timeout: float,
    stop: threading.Event | None,
    want_elites: bool,
    frame: Callable[..., None],
    report: Callable[[int, float], None],
    timing: dict[str, float],
) -> None:
    """The actuation loop on its own tick grid, the planner on a thread (module doc, docs/realtime.md)."""
    done = threading.Event()
    planner = _Planner(
        plant,
        controller,
        reference,
        t_start=t_start,
        horizon=horizon,
        model_dt=model_dt,
        preview=preview,
        stop=done,
        control_dt=control_dt,
        compensate=compensate,
    )
    planner.want_elites = want_elites
    planner.thread.start()
    skipped = tick = 0
    try:
        # the first generations are the warm-up (allocation, oneDNN primitives, a worker thread's first products):
        # the clock starts once WARMUP_GENERATIONS generations in a row each took at most WARMUP_AGE_SHARE of the
        # stale bound, with the first plan then younger than that share of the bound
        warm_s = WARMUP_AGE_SHARE * max_age
        end = time.monotonic() + first_timeout
        while True:
            # cleared before the check, waited on after it: a plan published in between is seen either way, and the
            # wait sleeps (a poll that returned at once spun this thread at 100 %, holding the interpreter lock and
            # a core, and the warm-up generations on 2 cores took 50–230 ms instead of 16–25)
            planner.published.clear()
            plan0 = planner.plan
            if planner.error is not None:
                raise planner.error
            if (
                plan0 is not None
                and plan0.generation >= WARMUP_GENERATIONS
                and planner.warm(warm_s)
                and time.monotonic() - plan0.t_recv <= warm_s
            ):
                break
            if time.monotonic() > end or not planner.thread.is_alive():
                plant.latest()  # a stopped hardware plant raises SafetyStop here
                took = "none" if plan0 is None else f"the last took {plan0.compute_s:.3g} s"
                raise RuntimeError(
                    f"first_plan_timeout_s: within {first_timeout:g} s the planner did not run "
                    f"{WARMUP_GENERATIONS} generations in a row of at most {WARMUP_AGE_SHARE:g} × max_plan_age_s = "
                    f"{warm_s:g} s each ({took})"
                )
            planner.published.wait(min(0.05, max(0.0, end - time.monotonic())))
        tick0 = time.monotonic()
        planner.tick0 = tick0  # delay compensation aims at this grid's ticks
        # the reference starts with the clock: the warm-up (the plant holding what reset commanded) is not
        # part of the run, which then covers the whole reference
        t_start = plant.latest().t
        planner.t_start = t_start
        k = tick = 0
        last_u: np.ndarray | None = None
        while True:
            t_tick = tick0 + tick * control_dt
            _sleep_until(t_tick)
            now = time.monotonic()
            if now - t_tick > control_dt:  # more than a period late: skip to the current tick, never burst
                late = math.floor((now - tick0) / control_dt + 1e-9)
                skipped += late - tick
                tick = late
                t_tick = tick0 + tick * control_dt
            if planner.error is not None:
                raise planner.error
            m = plant.latest()
            t = m.t - t_start
            if t > duration - control_dt / 2 or (stop is not None and stop.is_set()):
                break
            plan = planner.plan
            assert plan is not None
            age = time.monotonic() - plan.t_recv
            if age > max_age:
                u_hold = plan.input_at(plan.t_recv) if last_u is None else last_u
                reason = f"newest plan is {age * 1e3:.0f} ms old (bound {max_age * 1e3:.0f} ms); input held"
                stop_plant = getattr(plant, "safety_stop", None)
                if callable(stop_plant):  # a robot: its safety layer vents and records the event
                    stop_plant("plan_stale", reason, age_s=age, state_seq=plan.state_seq)
                else:
                    plant.actuate(u_hold, state_seq=plan.state_seq, hold_s=control_dt)
                raise SafetyStop(
                    SafetyEvent(
                        kind="plan_stale",
                        reason=reason,
                        t_robot=m.t,
                        stop=True,
                        command=tuple(float(v) for v in u_hold),
                        detail={"age_s": age, "state_seq": plan.state_seq},
                    )
                )
            u = plan.input_at(time.monotonic())
            sent = plant.actuate(u, state_seq=plan.state_seq, hold_s=control_dt, deadline=t_tick + slack)
            last_u = sent.u
            latency = sent.t_send - plan.t_recv
            rows.add(
                t=t,
                ref=reference.angles(np.array([t]))[0],
                x_meas=m.x,
                truth=m.truth,
                u=sent.u,
                plan=plan.angles,
                cost=plan.cost,
                compute=plan.compute_s,
                miss=sent.t_send > t_tick + slack,
                state_seq=plan.state_seq,
                latency=latency,
                age=age,
                lag=sent.t_send - t_tick,
                versions=plan.versions,
                lead=plan.lead_s,
            )
            frame(
                k,
                t,
                m.x,
                m.truth,
                sent.u,
                plan.angles,
                plan.compute_s,
                {
                    "plan_age_ms": age * 1e3,
                    "latency_ms": latency * 1e3,
                    "deadline_misses": float(rows.n_miss),
                },
                plan.elites,
            )
            tick += 1
            k += 1
            report(k, t)
    finally:
        done.set()
        planner.thread.join(timeout=30.0)
        if planner.set_shift is not None and not planner.thread.is_alive():
            planner.set_shift(
                control_dt
            )  # the controller may be reused: its warm start shifts by a period again
        # also when a stop ends the run: rows + skipped = the tick it ended on
        timing.update(ticks=float(tick), ticks_skipped=float(skipped), generations=float(planner.generations))


def _ms(v: np.ndarray, prefix: str) -> dict[str, float]:
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return {}
    return {
        f"{prefix}_median_ms": float(np.median(v)) * 1e3,
        f"{prefix}_p99_ms": float(np.percentile(v, 99)) * 1e3,
        f"{prefix}_max_ms": float(np.max(v)) * 1e3,
    }


def _timing_metrics(result: ExperimentResult, loop: str, timing: dict[str, float]) -> dict[str, float]:
    """The real-time figures of docs/realtime.md, summarised (ms)."""
    out: dict[str, float] = {"ticks_skipped": timing.get("ticks_skipped", 0.0)}
    if "ticks" in timing:
        out["control_ticks"] = timing["ticks"]
    if "generations" in timing:
        out["planner_generations"] = timing["generations"]
    for arr, prefix in (
        (result.latency_s, "latency"),
        (result.plan_age_s, "plan_age"),
        (result.send_lag_s, "jitter"),
        (result.plan_lead_s, "plan_lead"),
    ):
        if arr is not None and (loop == "wall" or prefix != "jitter"):  # jitter only where sends are timed
            out.update(_ms(np.asarray(arr, dtype=float), prefix))
    return out


def _events(control: RunControl | None, result: ExperimentResult) -> list[dict[str, Any]]:
    """The applied changes, each with ``step``: the first row whose plan ran with it (None: no row did)."""
    if control is None:
        return []
    out = []
    for ev in control.events:
        if ev["kind"] not in ("settings", "model"):  # recorded with its own step and time (record_event)
            out.append(ev)
            continue
        col = result.settings_version if ev["kind"] == "settings" else result.model_version
        key = "settings_version" if ev["kind"] == "settings" else "model_version"
        rows = np.flatnonzero(col >= ev[key]) if col is not None else np.array([], dtype=int)
        step = int(rows[0]) if len(rows) else None
        out.append({**ev, "step": step, "t": float(result.t[step]) if step is not None else ev["t"]})
    return out


def _result(rows: _Log, reference: Reference, horizon: int, control_dt: float, mode: str) -> ExperimentResult:
    n = len(rows)
    t_arr = np.array(rows.t)
    x_true = np.array(rows.xt) if rows.xt and len(rows.xt) == n else None
    result = ExperimentResult(
        t=t_arr,
        ref=np.array(rows.ref).reshape(n, 2),
        x_meas=np.array(rows.xm).reshape(n, 8),
        x_true=x_true,
        u=np.array(rows.u).reshape(n, 4),
        cost=np.array(rows.cost),
        plan=np.array(rows.plan).reshape(n, horizon + 1, 2),
        step_time_s=np.array(rows.st),
        deadline_miss=np.array(rows.miss, dtype=bool),
        segments=reference.segments(),
        state_seq=np.array(rows.seq, dtype=np.int64),
        latency_s=np.array(rows.latency, dtype=float) if mode == "realtime" else np.zeros(n),
        plan_age_s=np.array(rows.age, dtype=float) if mode == "realtime" else np.zeros(n),
        send_lag_s=np.array(rows.lag, dtype=float) if mode == "realtime" else np.zeros(n),
        settings_version=np.array([v[0] for v in rows.ver], dtype=np.int64),
        model_version=np.array([v[1] for v in rows.ver], dtype=np.int64),
        planner=np.array([v[2] for v in rows.ver], dtype=str),
    )
    result.metrics = compute_metrics(
        t_arr,
        result.ref,
        result.q,
        segments=result.segments,
        step_time_s=result.step_time_s,
        control_dt=control_dt,
    )
    return result
