"""The live view's "Planner" folder: the followed experiment's planner, its main parameters, pause and pace.

One :class:`PlannerFolder` per browser panel. While the panel follows a running experiment record, the folder
reads what it runs with (``GET /api/v1/experiments/{id}/control``) and every change an operator makes posts to
``POST /api/v1/experiments/{id}/control`` with the service's token, as the stop button posts its cancel: the
worker's :class:`~core.experiments.control.RunControl` takes it between two controller steps. The answer is
shown under the controls: the settings version the change runs as (from the next step on), or the refusal's
message, also put as a hint on the control it names.

Controls (bounds from the planner configs' schemas, :func:`core.control.planners.planner_config_classes`):

- ``Planner``: nempc, mppi, cem, ps. A switch keeps the shared fields (horizon, knots, cost, bounds) and the
  rollout budget (the new planner's samples = the old one's samples or population);
- ``Samples per step`` (NEMPC's population, the others' samples), ``σ (kPa)`` (sampling / mutation spread),
  ``λ (MPPI temperature)``, ``Iterations (CEM)``, ``Elite fraction`` (NEMPC, CEM): shown for the planner that has
  them;
- ``Angle weight q[6:8]`` (rad⁻²), ``Velocity weight q[4:6]`` ((rad/s)⁻²), ``Input weight r`` (kPa⁻², all four);
- ``Pause / resume`` and ``Real-time factor`` (plant seconds per wall second; 0 = as fast as it computes): simulated
  runs only.

Changes coalesce: while one request is in flight, later changes merge into the next one (a slider dragged across
its range is a few requests, not one per pixel). Requests run on a worker thread, never on viser's or the render
thread.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import viser

from app.live.scene import PLANNER_NAMES

log = logging.getLogger(__name__)

#: (status code, JSON body) of one control request: ``body`` None is a GET of the state.
ControlCall = Callable[[str, dict[str, Any] | None], tuple[int, dict[str, Any]]]

#: The planner kinds in the dropdown's order.
PLANNER_KINDS = ("nempc", "mppi", "cem", "ps")
#: How often (s) the folder re-reads the state while it waits for the run's control channel, or after a frame
#: showed settings it does not know.
STATE_RETRY_S = 1.0


def _schema_bounds(kind: str, field: str) -> tuple[float | None, float | None]:
    """(min, max) of planner ``kind``'s field ``field`` from its config's JSON schema (None where unbounded)."""
    from core.control.planners import planner_config_classes

    cls = planner_config_classes().get(kind)
    if cls is None or field not in cls.model_fields:
        return None, None
    prop = cls.model_json_schema()["properties"].get(field, {})
    lo = prop.get("minimum", prop.get("exclusiveMinimum"))
    hi = prop.get("maximum", prop.get("exclusiveMaximum"))
    return lo, hi


def size_field(kind: str) -> str:
    """The field that sizes planner ``kind``'s rollout budget: NEMPC's population, the others' samples."""
    return "population" if kind == "nempc" else "samples"


#: label -> (planner field, kinds that have it, step); "size" is population / samples.
PARAMS: dict[str, tuple[str, tuple[str, ...], float]] = {
    "Samples per step": ("size", PLANNER_KINDS, 1),
    "σ (kPa)": ("sigma", PLANNER_KINDS, 0.5),
    "λ (MPPI temperature)": ("temperature", ("mppi",), 0.01),
    "Iterations (CEM)": ("iterations", ("cem",), 1),
    "Elite fraction": ("elite_fraction", ("nempc", "cem"), 0.01),
}


class PlannerFolder:
    """The "Planner" folder of one panel (module docstring). ``call`` makes one control request; ``follow`` is
    called from the render thread with what the panel shows; ``on_frame`` with each drawn frame."""

    def __init__(self, gui: Any, call: ControlCall) -> None:
        self._call = call
        self._lock = threading.RLock()
        self.experiment: str | None = None  # the record id the folder controls (None: none)
        self.state: dict[str, Any] | None = None  # the newest control state read or answered
        self._pending: dict[str, Any] = {}
        self._busy = False
        self._last_get = 0.0
        self._getting = False
        self.answers: list[dict[str, Any]] = []  # every answer, for tests and tools: {"status", "body"}
        with gui.add_folder("Planner", expand_by_default=False):
            self.md = gui.add_markdown("Follow a running experiment to change its planner.")
            self.kind = gui.add_dropdown(
                "Planner", options=PLANNER_KINDS, initial_value="nempc", disabled=True
            )
            self.params: dict[str, Any] = {}
            for label, (field, _kinds, step) in PARAMS.items():
                lo, hi = _schema_bounds("nempc" if field in ("size", "elite_fraction") else _kinds[0],
                                        "population" if field == "size" else field)  # fmt: skip
                self.params[label] = gui.add_number(label, initial_value=lo or 0.0, min=lo, max=hi, step=step,
                                                    disabled=True)  # fmt: skip
            self.q_angle = gui.add_slider(
                "Angle weight q[6:8]", min=0.0, max=500.0, step=1.0, initial_value=50.0, disabled=True
            )
            self.q_velocity = gui.add_slider(
                "Velocity weight q[4:6]", min=0.0, max=5.0, step=0.01, initial_value=0.1, disabled=True
            )
            self.r = gui.add_number("Input weight r", initial_value=1e-4, min=0.0, step=1e-5, disabled=True)
            self.pause = gui.add_button("Pause / resume", icon=viser.Icon.PLAYER_PAUSE, disabled=True)
            self.rtf = gui.add_slider(
                "Real-time factor", min=0.0, max=10.0, step=0.1, initial_value=0.0, disabled=True,
                hint="plant seconds per wall second (0: as fast as it computes)",
            )  # fmt: skip
            self.answer_md = gui.add_markdown("")
        self.kind.on_update(self._on_kind)
        for label, handle in self.params.items():
            handle.on_update(lambda e, lb=label: self._on_param(e, lb))
        self.q_angle.on_update(self._on_q)
        self.q_velocity.on_update(self._on_q)
        self.r.on_update(self._on_r)
        self.pause.on_click(self._on_pause)
        self.rtf.on_update(self._on_rtf)
        self._controls: list[Any] = [self.kind, *self.params.values(), self.q_angle, self.q_velocity, self.r,
                                     self.pause, self.rtf]  # fmt: skip

    # ----- the panel's side ------------------------------------------------------------------------------------
    def follow(self, experiment: str | None, running: bool) -> None:
        """The panel shows ``experiment`` (a stream's id), running or not. Only a running experiment record (a
        numeric id) can be changed."""
        eid = experiment if experiment is not None and experiment.isdigit() and running else None
        with self._lock:
            if eid == self.experiment:
                want = eid is not None and self.state is None
            else:
                self.experiment, self.state, self._pending = eid, None, {}
                want = eid is not None
                self._set_enabled(False)
                self.answer_md.content = ""
                self.md.content = (
                    f"Experiment **{eid}**: reading its planner…"
                    if eid is not None
                    else "Follow a running experiment to change its planner."
                )
        if want:
            self._get_state()

    def on_frame(self, metrics: dict[str, Any]) -> None:
        """A drawn frame's metrics: re-read the state (at most once a second) while the frame ran with newer
        settings than the state the folder shows."""
        ver = metrics.get("settings_version")
        with self._lock:
            st = self.state
        if st is not None and isinstance(ver, int) and ver > int(st.get("settings_version", 0)):
            self._get_state()

    # ----- requests -------------------------------------------------------------------------------------------
    def _get_state(self) -> None:
        now = time.monotonic()
        with self._lock:
            if self._getting or now - self._last_get < STATE_RETRY_S or self.experiment is None:
                return
            self._getting, self._last_get = True, now
            eid = self.experiment
        threading.Thread(target=self._read, args=(eid,), name="live-control-get", daemon=True).start()

    def _read(self, eid: str) -> None:
        try:
            status, body = self._call(eid, None)
        except Exception as exc:  # the service unreachable: say so, retried on the next tick
            status, body = 0, {"detail": str(exc)}
        finally:
            with self._lock:
                self._getting = False
        if status == 200 and body.get("planner"):
            self._show_state(eid, body)
        elif status not in (200, 0):
            with self._lock:
                if self.experiment == eid:
                    self.md.content = f"Experiment **{eid}**: {body.get('detail', f'HTTP {status}')}"

    def submit(self, body: dict[str, Any]) -> None:
        """Queue ``body`` (an ExperimentControl request) for the followed experiment; merged with any change not
        yet sent."""
        with self._lock:
            if self.experiment is None:
                return
            for key, value in body.items():
                if key == "planner" and isinstance(self._pending.get("planner"), dict):
                    self._pending["planner"] = {**self._pending["planner"], **value}
                else:
                    self._pending[key] = value
                if key in ("realtime_factor", "clear_realtime_factor"):  # the newer pace wins
                    other = "clear_realtime_factor" if key == "realtime_factor" else "realtime_factor"
                    self._pending.pop(other, None)
            if self._busy:
                return
            self._busy = True
        threading.Thread(target=self._drain, name="live-control-post", daemon=True).start()

    def _drain(self) -> None:
        while True:
            with self._lock:
                body, self._pending = self._pending, {}
                eid = self.experiment
                if not body or eid is None:
                    self._busy = False
                    return
            try:
                status, answer = self._call(eid, body)
            except Exception as exc:
                status, answer = 0, {"detail": f"the service did not answer: {exc}"}
            if status == 200:
                self._show_state(eid, answer)
                self.answer_md.content = (
                    f"✓ accepted: settings v{answer.get('requested_settings_version', '?')} from the next step"
                    + (" · paused" if answer.get("paused") else "")
                )
                for handle in self._controls:
                    if getattr(handle, "hint", None) and handle is not self.rtf:
                        handle.hint = None
            else:
                self._show_refusal(body, answer, status)
            # last: an answer on record has been shown (its text, hints and the run's values)
            self.answers.append({"status": status, "body": answer, "request": body})

    def _show_refusal(self, body: dict[str, Any], answer: dict[str, Any], status: int) -> None:
        errors = answer.get("errors") or []
        field = str(errors[0].get("field", "")) if errors else ""
        msg = str(errors[0].get("message", "")) if errors else ""
        text = (
            f"{field.removeprefix('body.')}: {msg}" if field else str(answer.get("detail", f"HTTP {status}"))
        )
        self.answer_md.content = f"✗ refused: {text}"
        handle = self._control_for(field)
        if handle is not None:
            handle.hint = f"refused: {msg or text}"
        with self._lock:  # show the values the run keeps
            st, eid = self.state, self.experiment
        if st is not None and eid is not None:
            self._show_state(eid, st)

    def _control_for(self, field: str) -> Any:
        """The control a refused ``body.<field>`` names (None: none of ours)."""
        name = field.removeprefix("body.").removeprefix("planner.")
        if name == "planner":
            return self.kind
        if name in ("population", "samples"):
            return self.params["Samples per step"]
        if name == "q":
            return self.q_angle
        if name == "r":
            return self.r
        if name == "realtime_factor":
            return self.rtf
        if name == "paused":
            return self.pause
        return next((self.params[lb] for lb, (f, _, _) in PARAMS.items() if f == name), None)

    # ----- showing the state --------------------------------------------------------------------------------
    def _show_state(self, eid: str, state: dict[str, Any]) -> None:
        with self._lock:
            if eid != self.experiment:
                return
            cfg = state.get("planner") or {}
            kind = str(cfg.get("planner", "nempc"))
            # programmatic assignments: their update events carry no client and post nothing
            if self.kind.value != kind:
                self.kind.value = kind  # type: ignore[misc]
            for label, (field, kinds, _) in PARAMS.items():
                handle = self.params[label]
                handle.visible = kind in kinds
                key = size_field(kind) if field == "size" else field
                if kind in kinds and isinstance(cfg.get(key), int | float):
                    lo, hi = _schema_bounds(kind, key)
                    handle.min, handle.max = lo, hi
                    if handle.value != cfg[key]:
                        handle.value = cfg[key]
            q = cfg.get("q") or []
            if len(q) == 8:
                if self.q_angle.value != float(q[6]):
                    self.q_angle.value = min(float(q[6]), 500.0)  # type: ignore[misc]
                if self.q_velocity.value != float(q[4]):
                    self.q_velocity.value = min(float(q[4]), 5.0)  # type: ignore[misc]
            r = cfg.get("r") or []
            if r and self.r.value != float(r[0]):
                self.r.value = float(r[0])  # type: ignore[misc]
            rtf = state.get("realtime_factor")
            want = 0.0 if rtf is None else min(float(rtf), 10.0)
            if self.rtf.value != want:
                self.rtf.value = want  # type: ignore[misc]
            self._set_enabled(True)
            self.md.content = (
                f"Experiment **{eid}** runs **{PLANNER_NAMES.get(kind, kind)}** · settings "
                f"v{state.get('settings_version', 0)} (requested v{state.get('requested_settings_version', 0)})"
                + (" · **paused**" if state.get("paused") else "")
                + (f" · paced {float(rtf):g}×" if rtf is not None else "")
            )
            self.state = state  # last: a reader that sees the state sees the controls showing it

    def _set_enabled(self, on: bool) -> None:
        for handle in self._controls:
            handle.disabled = not on

    # ----- the controls' callbacks ----------------------------------------------------------------------------
    def _config(self) -> dict[str, Any]:
        with self._lock:
            return dict((self.state or {}).get("planner") or {})

    def _on_kind(self, event: Any) -> None:
        if event.client is None:
            return
        cfg = self._config()
        old = str(cfg.get("planner", "nempc"))
        new = str(self.kind.value)
        if new == old or not cfg:
            return
        # the same rollout budget: the old planner's population / samples
        budget = cfg.get(size_field(old))
        change: dict[str, Any] = {"planner": new}
        if isinstance(budget, int):
            lo, hi = _schema_bounds(new, size_field(new))
            change[size_field(new)] = int(min(max(budget, lo or budget), hi or budget))
        self.submit({"planner": change})

    def _on_param(self, event: Any, label: str) -> None:
        if event.client is None:
            return
        field, kinds, _ = PARAMS[label]
        kind = str(self._config().get("planner", "nempc"))
        if kind not in kinds:
            return
        value = self.params[label].value
        key = size_field(kind) if field == "size" else field
        if key in ("population", "samples", "iterations"):
            value = round(float(value))
        self.submit({"planner": {key: value}})

    def _on_q(self, event: Any) -> None:
        """Either weight slider: q with both sliders' values (so two quick changes do not undo each other)."""
        if event.client is None:
            return
        q = list(self._config().get("q") or [])
        if len(q) != 8:
            return
        q[4] = q[5] = float(self.q_velocity.value)
        q[6] = q[7] = float(self.q_angle.value)
        self.submit({"planner": {"q": q}})

    def _on_r(self, event: Any) -> None:
        if event.client is None:
            return
        self.submit({"planner": {"r": [float(self.r.value)] * 4}})

    def _on_pause(self, event: Any) -> None:
        with self._lock:
            paused = bool((self.state or {}).get("paused"))
        self.submit({"paused": not paused})

    def _on_rtf(self, event: Any) -> None:
        if event.client is None:
            return
        v = float(self.rtf.value)
        self.submit({"clear_realtime_factor": True} if v <= 0 else {"realtime_factor": v})
