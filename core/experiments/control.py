"""Changing a running experiment: planner settings, the planner itself, a model hot swap, pause and pace.

A :class:`RunControl` is the handle of one running experiment. Any thread (the live view, the REST API through
the job's control channel, an online refit) asks for a change; the change takes effect **between two controller
steps**, on the thread that runs the steps (the loop itself, or the asynchronous planner's thread), so no step is
lost and none runs half-changed:

- :meth:`RunControl.update_planner`: a partial planner spec merged onto the current one and validated (a new
  ``planner`` key switches the planner). Cost weights and bounds (``SamplingPlanner.LIVE_FIELDS``) are taken in
  place with the warm start kept; any other change builds a new planner from the same model, its last applied
  input carried over. The model step ``dt``, the ``horizon`` and ``control_dt`` stay fixed while a run lasts
  (the recorded plan has one shape). Each accepted change raises ``settings_version`` by one.
- :meth:`RunControl.swap_model`: a new model (same ``dt``), rolled out from the next step on, warm start kept;
  raises ``model_version`` by one.
- :meth:`RunControl.pause` / :meth:`RunControl.resume` and :meth:`RunControl.set_realtime_factor`: a simulated
  run waits between steps while paused, and paces plant time to ``realtime_factor`` × wall time when one is set
  (None: as fast as it computes). Real-time runs ignore both (their clock is the wall clock).

The runner records, per row, the ``settings_version``, ``model_version`` and ``planner`` the step ran with, and
every applied change as an event (``ExperimentResult.meta["events"]``: step, t, kind, versions, what changed).

**Counterfactual branches** (simulated time only): a sink added with :meth:`RunControl.add_fork_sink` is called
before a step that applies a queued model swap, with a :class:`ForkPoint` — deep copies of the plant and of the
planner as they are then, before the step's measurement. :func:`run_branch` steps such a copy on with any model
(the swapped-in one, the one it replaces, the run's first one) exactly as the runner steps the run itself, so
the same seconds can be compared from the same state, with the same noise and planner draws: what the swap did,
not what a different trajectory did (the adaptation experiment's paired swap check, docs/learning.md).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.control.planners import make_planner, planner_config, planner_kind

#: Planner fields that cannot change while a run lasts (the plan's shape and the model's step).
FIXED_FIELDS = ("horizon", "dt", "control_dt")


@dataclass
class _Change:
    kind: str  # "settings" | "model"
    config: Any = None
    model: Any = None
    info: dict[str, Any] = field(default_factory=dict)
    version: int = 0


class RunControl:
    """The handle of one running experiment (see the module docstring). Thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pending: list[_Change] = []
        self._config: Any = None  # the newest accepted planner config (applied or pending)
        self._requested_settings = 0
        self._requested_models = 0
        #: Versions of what the steps now run with (0: as the run started).
        self.settings_version = 0
        self.model_version = 0
        #: Applied changes, in order: dicts with step, t, kind, settings_version, model_version, and the change.
        self.events: list[dict[str, Any]] = []
        self._running = threading.Event()
        self._running.set()
        self.realtime_factor: float | None = None
        self._bound = False
        #: Called by the runner once per logged row: ``fn(t, x_meas, u, truth)`` (an online refit's buffer).
        self.row_sinks: list[Any] = []
        #: Called by a simulated run before a step that applies a model swap: ``fn(ForkPoint)`` (module docstring).
        self.fork_sinks: list[Any] = []
        self._model_now: Any = None
        self._model_info: dict[str, Any] = {}

    # ------------------------------------------------------------------ asked from any thread
    @property
    def config(self) -> Any:
        """The newest accepted planner config (None before the run binds its planner)."""
        with self._lock:
            return self._config

    @property
    def requested_versions(self) -> tuple[int, int]:
        """(settings, model) versions of the newest accepted requests (applied at the next step)."""
        with self._lock:
            return self._requested_settings, self._requested_models

    def update_planner(self, changes: dict[str, Any], *, source: str = "user") -> int:
        """Merge ``changes`` (planner spec fields; ``planner`` switches the kind) onto the current config, validate,
        and queue it for the next step. Returns the settings version it will run as. Raises ValueError naming the
        field (an unknown field, a bound left, a fixed field changed, a run not started)."""
        if not isinstance(changes, dict) or not changes:
            raise ValueError("planner: give the fields to change")
        with self._lock:
            if self._config is None:
                raise ValueError("planner: the experiment has not started its planner yet")
            cur = self._config
            base = cur.model_dump()
            kind = planner_kind({**base, **changes}) if "planner" in changes else planner_kind(cur)
            if kind != planner_kind(cur):  # a new planner keeps the shared fields, not the old one's own
                from core.control.config import SamplingConfig

                base = {k: v for k, v in base.items() if k in SamplingConfig.model_fields}
            merged = {**base, **changes, "planner": kind}
            new = planner_config(merged)
            for name in FIXED_FIELDS:
                if getattr(new, name) != getattr(cur, name):
                    raise ValueError(f"{name}: fixed while the experiment runs ({getattr(cur, name)!r})")
            self._requested_settings += 1
            version = self._requested_settings
            self._config = new
            self._pending.append(
                _Change("settings", config=new, info={"source": source, "changes": changes}, version=version)
            )
            return version

    def swap_model(self, model: Any, *, label: str, source: str = "user", **info: Any) -> int:
        """Queue ``model`` to replace the planner's model at the next step. Returns the model version. Raises
        ValueError (``dt``) for a model of another step than the planner's."""
        with self._lock:
            model_dt = getattr(model, "dt", None)
            cfg_dt = getattr(self._config, "dt", None)
            if model_dt is not None and cfg_dt is not None and abs(float(model_dt) - float(cfg_dt)) > 1e-9:
                raise ValueError(f"dt: the new model's {model_dt} s differs from the planner's {cfg_dt} s")
            self._requested_models += 1
            version = self._requested_models
            self._pending.append(
                _Change(
                    "model", model=model, info={"source": source, "model": label, **info}, version=version
                )
            )
            return version

    def record_event(
        self, kind: str, *, step: int | None = None, t: float | None = None, **info: Any
    ) -> None:
        """Record an event that changes nothing by itself (e.g. a refit's gate decision) at row ``step`` / run time
        ``t`` (s) into ``meta["events"]``, with the versions in effect then."""
        with self._lock:
            self.events.append({"step": step, "t": t, "kind": kind, "settings_version": self.settings_version,
                                "model_version": self.model_version, **info})  # fmt: skip

    def add_row_sink(self, fn: Any) -> None:
        """Have ``fn(t, x_meas, u, truth)`` called on the loop's thread after each logged row (keep it O(1))."""
        self.row_sinks.append(fn)

    def current_model(self) -> tuple[Any, int, dict[str, Any]]:
        """(model, model_version, what put it in: the swap's ``source``, ``model`` label and its other info) of
        the steps now: the run's first model (version 0, info {}) until a swap is applied."""
        with self._lock:
            return self._model_now, self.model_version, dict(self._model_info)

    def _model_applied(self, change: _Change) -> None:
        """The loop applied the model swap ``change``: what :meth:`current_model` answers from now on."""
        with self._lock:
            self.model_version = change.version
            self._model_now, self._model_info = change.model, dict(change.info)

    def add_fork_sink(self, fn: Any) -> None:
        """Have ``fn(point)`` called on the loop's thread with a :class:`ForkPoint` before each step of a simulated run
        that applies a model swap (the plant and the planner copied; the run itself is not touched)."""
        self.fork_sinks.append(fn)

    def pending_model(self) -> tuple[Any, int] | None:
        """(model, version) of the newest model swap queued for the next step, or None."""
        with self._lock:
            for change in reversed(self._pending):
                if change.kind == "model":
                    return change.model, change.version
        return None

    def pause(self) -> None:
        """Hold a simulated run between two steps until :meth:`resume` (a stop still ends it)."""
        self._running.clear()

    def resume(self) -> None:
        self._running.set()

    @property
    def paused(self) -> bool:
        return not self._running.is_set()

    def set_realtime_factor(self, factor: float | None) -> None:
        """Pace a simulated run to ``factor`` × wall time (None: as fast as it computes). 0 < factor ≤ 1000."""
        if factor is not None and not (np.isfinite(factor) and 0 < factor <= 1000):
            raise ValueError(f"realtime_factor: {factor!r} is not in (0, 1000]")
        self.realtime_factor = None if factor is None else float(factor)

    # ------------------------------------------------------------------ the run's side
    def wrap(self, controller: Any, *, model: Any, device: Any = None) -> LiveController:
        """The controller the runner steps: ``controller`` with this handle's changes applied between steps."""
        with self._lock:
            if self._bound:
                raise RuntimeError("RunControl: already bound to a run")
            self._bound = True
            self._config = getattr(controller, "config", None)
            self._model_now = model
        return LiveController(self, controller, model=model, device=device)

    def _take(self) -> list[_Change]:
        with self._lock:
            out, self._pending = self._pending, []
            return out

    def wait_running(self, stop: threading.Event | None, poll_s: float = 0.05) -> float:
        """Block while paused (returns at once if not); returns the seconds spent paused."""
        if self._running.is_set():
            return 0.0
        t0 = time.monotonic()
        while not self._running.wait(poll_s):
            if stop is not None and stop.is_set():
                break
        return time.monotonic() - t0


class LiveController:
    """A controller whose settings and model :class:`RunControl` may change between two steps.

    It satisfies the runner's ``Controller`` protocol and hands every other attribute (``last_plan``,
    ``last_cost``, ``elite_angles``, ``config``, ...) to the planner it runs now. After each step,
    ``step_versions`` is the (settings_version, model_version, planner) the step ran with.
    """

    def __init__(self, control: RunControl, planner: Any, *, model: Any, device: Any = None) -> None:
        self._control = control
        self._planner = planner
        self._model = model
        self._device = device
        self._k = 0
        self._t = 0.0
        self.step_versions: tuple[int, int, str] = (0, 0, planner_kind(planner.config))

    @property
    def planner(self) -> Any:
        """The planner the steps run now."""
        return self._planner

    def __getattr__(self, name: str) -> Any:  # only for names not found on this object
        return getattr(self._planner, name)

    def set_warm_start_shift(self, elapsed_s: float) -> None:
        """Shift the running planner's next warm start by ``elapsed_s`` (s), where it can."""
        fn = getattr(self._planner, "set_warm_start_shift", None)
        if callable(fn):
            fn(elapsed_s)

    def reset(self, x0: np.ndarray | None = None) -> None:
        self._planner.reset(x0)

    def mark(self, k: int, t: float) -> None:
        """The row and run time (s) the next step belongs to (for the events' record; the runner sets each event's
        ``step`` afterwards to the first row that ran with it)."""
        self._k, self._t = int(k), float(t)

    def step(self, x_meas: np.ndarray, x_goal: np.ndarray) -> np.ndarray:
        for change in self._control._take():
            self._apply(change, np.asarray(x_meas, dtype=float))
        u = self._planner.step(x_meas, x_goal)
        c = self._control
        self.step_versions = (c.settings_version, c.model_version, planner_kind(self._planner.config))
        return u

    def _apply(self, change: _Change, x_meas: np.ndarray) -> None:
        c = self._control
        old = self._planner
        if change.kind == "model":
            self._planner = with_model(old, change.model, x_meas, self._device)
            self._model = change.model
            c._model_applied(change)
        else:
            taken = getattr(old, "apply_settings", None)
            in_place = bool(callable(taken) and taken(change.config))
            if not in_place:
                self._rebuild(change.config, self._model, x_meas)
            c.settings_version = change.version
            change.info["in_place"] = in_place
        c.events.append(
            {
                "step": self._k,
                "t": self._t,
                "kind": change.kind,
                "settings_version": c.settings_version,
                "model_version": c.model_version,
                "planner": planner_kind(self._planner.config),
                **change.info,
            }
        )

    def _rebuild(self, config: Any, model: Any, x_meas: np.ndarray) -> None:
        self._planner = rebuilt(self._planner, config, model, x_meas, self._device)


def rebuilt(old: Any, config: Any, model: Any, x_meas: np.ndarray, device: Any = None) -> Any:
    """A new planner of ``config`` on ``model``, reset at ``x_meas``, with ``old``'s last applied input."""
    new = make_planner(config, model, device if device is not None else old.device)
    new.reset(x_meas)
    u_prev = getattr(old, "u_prev", None)
    if u_prev is not None and hasattr(new, "u_prev"):
        new.u_prev = u_prev.clone().clamp(config.u_min, config.u_max)  # the last applied input carries over
    return new


def with_model(planner: Any, model: Any, x_meas: np.ndarray, device: Any = None) -> Any:
    """``planner`` rolling out ``model`` from its next step: swapped in place (warm start kept) where the planner
    can, else a rebuilt planner (:func:`rebuilt`). Returns the planner to step."""
    swap = getattr(planner, "swap_model", None)
    if callable(swap):
        swap(model)
        return planner
    return rebuilt(planner, planner.config, model, x_meas, device)


@dataclass
class ForkPoint:
    """A simulated run just before the step that applies a model swap (copies: stepping them changes nothing of
    the run). plant / planner: deep copies, the plant before the step's measurement; model: the model the step
    swaps in, version its model version; k: the row, t: run time (s) of the step; the rest as the runner steps:
    reference, control_dt (s), horizon (model steps), model_dt (s), preview, t_start (the plant time of t = 0),
    duration (s: the run's length; a branch ends where the run would)."""

    plant: Any
    planner: Any
    model: Any
    version: int
    k: int
    t: float
    reference: Any
    control_dt: float
    horizon: int
    model_dt: float
    preview: bool
    t_start: float
    duration: float = float("inf")


def run_branch(
    point: ForkPoint, model: Any | None, seconds: float, *, reseed: int | None = None
) -> dict[str, np.ndarray]:
    """Step a copy of the forked run on for ``seconds`` (s) of run time, the planner rolling out ``model`` (None:
    the model the planner had before the swap), as the simulated runner steps (measure, plan, step the plant by
    control_dt; no further than the run's ``duration``, as the run itself would). Copies the point's plant and planner again, so one point serves several branches. reseed: draw
    the planner's random numbers from this seed instead of the run's (the same state and sensor noise, other
    planner draws: the spread of the closed loop itself); the planner must have a ``generator``. Returns
    ``{"t": (n,) s, "ref": (n, 2) rad, "q": (n, 2) rad (true angles where the plant has them, else measured),
    "u": (n, 4) kPa}``."""
    import copy

    from core.state import ANGLES

    plant = copy.deepcopy(point.plant)
    planner = copy.deepcopy(point.planner)
    if reseed is not None:
        gen = getattr(planner, "generator", None)
        if gen is None or not callable(getattr(gen, "manual_seed", None)):
            raise ValueError(
                f"reseed: the planner {type(planner).__name__} has no random generator to reseed"
            )
        gen.manual_seed(int(reseed))
    n = max(1, round(seconds / point.control_dt))
    ts, refs, qs, us = [], [], [], []
    for i in range(n):
        t = plant.t - point.t_start
        if i > 0 and t > point.duration - point.control_dt / 2:  # the runner's own end-of-run test
            break
        x_meas = np.asarray(plant.measure().x, dtype=float)
        if i == 0 and model is not None:
            planner = with_model(planner, model, x_meas)
        goal = point.reference.goal(t, point.horizon, point.model_dt, preview=point.preview)
        u = np.asarray(planner.step(x_meas, goal), dtype=float)
        truth = plant.ground_truth()
        q = (truth if truth is not None else x_meas)[ANGLES]
        ts.append(t)
        refs.append(point.reference.angles(np.array([t]))[0])
        qs.append(np.asarray(q, dtype=float))
        us.append(u)
        plant.step(u, point.control_dt)
        plant.drain_samples()
    return {"t": np.array(ts), "ref": np.array(refs), "q": np.array(qs), "u": np.array(us)}
