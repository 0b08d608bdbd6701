"""The stages of a pipeline as they happen: which ran, when, how far, and an ETA that is not a guess.

:class:`StageBoard` wraps the progress callback of a reproduce run (core.experiments.reproduce). Reproduce
announces each stage with a progress event whose message names it ("datasets: rig", "training N_sim",
"experiment rig_combined", "figures"); everything between two announcements is the running stage's own
progress. The board keeps one :class:`Stage` per announcement (planned ahead from the preset, so that queued
stages are listed too; a stage reproduce announces that the plan lacks is added where it happens), writes them
to ``stages.json`` in the pipeline's artifact directory on every change of state, and passes each event on
with

- the experiment's length added to its time ("rig_combined: t = 1.5 s" → "rig_combined: t = 1.5 s of 12 s"),
- an ETA (s) once one is meaningful: none before a stage has finished and the running one has progress of its
  own; then the running stage's rest at its own rate plus every later stage at the rate its group (data,
  training, experiments) ran at so far,
- ``pipeline_stage`` (the running stage's index, 0-based) and ``pipeline_stages`` (how many) in its metrics, so
  that a page re-reads ``stages.json`` when the stage changes.

Times are UTC ISO 8601 strings; ``work`` is what a stage's rate is measured in: seconds of simulated time for an
experiment, the stage's share of the progress bar otherwise.
"""

from __future__ import annotations

import json
import os
import re
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from core.progress import ProgressCallback, ProgressEvent

#: The file the board writes, in the pipeline's artifact directory.
STAGES_FILE = "stages.json"
#: How many of the latest progress messages ``stages.json`` keeps (the page's log).
RECENT = 40
#: Announcements of a stage by reproduce (a message starting so); any other message is the running stage's own.
_ANNOUNCE = re.compile(r"^(datasets: |training |experiment |open-loop model checks|figures$|recording )")
#: The pipeline job's own last stage (after reproduce): the records of what it made.
RECORDING = "recording the pipeline's datasets, models and experiments"
#: Seconds between two writes of ``stages.json`` while a stage runs (every change of state is written at once).
WRITE_EVERY_S = 2.0
_TIME = re.compile(r"^(?P<head>.*\bt = [0-9.]+ s)$")


def _now() -> str:
    return datetime.now(UTC).replace(tzinfo=None).isoformat(timespec="seconds") + "Z"


@dataclass
class Stage:
    """One stage: ``key`` the announcing message, ``label`` the words shown, ``group`` data | training |
    experiment | other, ``lo``–``hi`` its span of the whole progress (0–1), ``work`` its size in its group's
    unit (s of simulated time for experiments, else hi − lo), ``duration_s`` an experiment's length (s)."""

    key: str
    label: str
    group: str
    lo: float
    hi: float
    work: float
    duration_s: float | None = None
    state: str = "queued"
    started_at: str | None = None
    finished_at: str | None = None
    fraction: float = 0.0
    message: str = ""
    wall_s: float | None = None
    _t0: float | None = field(default=None, repr=False)


def group_of(key: str) -> str:
    if key.startswith("datasets"):
        return "data"
    if key.startswith("training"):
        return "training"
    if key.startswith("experiment "):
        return "experiment"
    return "other"


def label_of(key: str) -> str:
    """The words of a stage for an operator ("training N_sim" → "training the surrogate (N_sim)")."""
    words = {
        "datasets: analytical": "datasets on the analytical model",
        "datasets: rig": "datasets on the rig (and held-out runs)",
        "training N_sim": "training the surrogate (N_sim)",
        "training N_err (combined)": "training the error model on the surrogate (combined model)",
        "training N_err on the analytical model (hybrid)": "training the error model on the analytical model "
        "(hybrid model)",
        "open-loop model checks": "open-loop model checks",
        "figures": "figures",
        RECORDING: "recording the datasets, models and experiments",
    }
    if key in words:
        return words[key]
    if key.startswith("training N_err with the last"):
        return key.replace("training N_err", "training the error model", 1)
    return key


def plan_stages(params: dict[str, Any]) -> list[Stage]:
    """The stages a reproduce with the pipeline's ``params`` (preset, seed, planners) announces, in order, with
    the progress spans reproduce gives them (its module docstring). Empty when the preset is unknown: the board
    then lists stages as they are announced."""
    try:
        from core.experiments.presets import get_preset
        from core.experiments.references import make_reference
        from core.experiments.reproduce import TABLE2_EXPERIMENTS
    except ImportError:
        return []
    try:
        p = get_preset(params.get("preset", "smoke"))
        refs = p.references(int(params.get("seed", 0)))
        lengths = {k: float(make_reference(v).duration) for k, v in refs.items()}
    except Exception:
        return []
    out = [
        Stage("datasets: analytical", "", "data", 0.0, 0.06, 0.06),
        Stage("datasets: rig", "", "data", 0.06, 0.15, 0.09),
        Stage("training N_sim", "", "training", 0.15, 0.40, 0.25),
        Stage("training N_err (combined)", "", "training", 0.40, 0.55, 0.15),
    ]
    if p.hybrid:
        hi = 0.60 if p.error_history > 1 else 0.62
        out.append(
            Stage("training N_err on the analytical model (hybrid)", "", "training", 0.55, hi, hi - 0.55)
        )
    if p.error_history > 1:
        lo = 0.60 if p.hybrid else 0.55
        key = f"training N_err with the last {p.error_history} states (variant)"
        out.append(Stage(key, "", "training", lo, 0.62, 0.62 - lo))
    out.append(Stage("open-loop model checks", "", "other", 0.62, 0.62, 0.0))
    names = [
        ("sim_surrogate", "steps"), ("rig_surrogate", "steps"), ("rig_combined", "steps"),
        ("rig_combined_sine", "sine"), ("rig_combined_ramp", "ramp"),
        ("rig_combined_sine_preview", "sine"), ("rig_combined_ramp_preview", "ramp"),
    ]  # fmt: skip
    if p.hybrid:
        names.append(("rig_hybrid", "steps"))
    if p.error_history > 1:
        names.append(("rig_history", "steps"))
    for planner in params.get("planners") or ():
        if planner != "nempc":
            names += [(f"{n}@{planner}", r) for n, r in names[:3] if n in TABLE2_EXPERIMENTS]
    total = sum(lengths.get(r, 1.0) for _n, r in names) or 1.0
    lo = 0.62
    for n, r in names:
        length = lengths.get(r, 1.0)
        hi = lo + 0.37 * length / total
        out.append(Stage(f"experiment {n}", "", "experiment", lo, hi, length, duration_s=length))
        lo = hi
    out.append(Stage("figures", "", "other", 0.99, 1.0, 0.01))
    out.append(Stage(RECORDING, "", "other", 1.0, 1.0, 0.0))
    for s in out:
        s.label = label_of(s.key)
    return out


class StageBoard:
    """Wraps ``forward`` (the job's progress callback); see the module docstring. ``out``: where
    ``stages.json`` goes; ``on_stage_end(stage)``: called when a stage has finished (records its outputs)."""

    def __init__(
        self,
        forward: ProgressCallback,
        out: Path,
        stages: list[Stage],
        *,
        on_stage_end: Callable[[Stage], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.forward = forward
        self.path = out / STAGES_FILE
        self.stages = stages
        self.on_stage_end = on_stage_end
        self.clock = clock
        self.current: Stage | None = None
        self.recent: list[dict[str, Any]] = []
        self.t0 = clock()
        self.state = "running"
        self._last_message = ""
        self._written = -1e9
        self.write()

    # ------------------------------------------------------------------------------ the callback

    def __call__(self, ev: ProgressEvent) -> None:
        msg = ev.message
        if _ANNOUNCE.match(msg) and (self.current is None or msg != self.current.key):
            self._start(msg, ev.fraction)
        elif msg.startswith("done in "):
            self._finish_current()
        cur = self.current
        if cur is not None and cur.hi > cur.lo:
            cur.fraction = min(max((ev.fraction - cur.lo) / (cur.hi - cur.lo), 0.0), 1.0)
        if cur is not None and cur.duration_s and _TIME.match(msg):
            msg = f"{msg} of {cur.duration_s:g} s"
        if cur is not None and msg != cur.key:
            cur.message = msg
        if msg and msg != self._last_message:
            self._last_message = msg
            self.recent.append({"at": _now(), "message": msg})
            del self.recent[:-RECENT]
        metrics = dict(ev.metrics)
        if cur is not None:
            metrics["pipeline_stage"] = float(self.stages.index(cur))
            metrics["pipeline_stages"] = float(len(self.stages))
        if self.clock() - self._written >= WRITE_EVERY_S:
            self.write()
        self.forward(ProgressEvent(ev.fraction, msg, self.eta(), metrics))

    def _start(self, key: str, fraction: float) -> None:
        self._finish_current()
        stage = next((s for s in self.stages if s.key == key and s.state == "queued"), None)
        if stage is None:  # announced but not planned: listed where it happens
            stage = Stage(key, label_of(key), group_of(key), fraction, fraction, 0.0)
            at = next((i for i, s in enumerate(self.stages) if s.state == "queued"), len(self.stages))
            self.stages.insert(at, stage)
        for s in self.stages[: self.stages.index(stage)]:
            if s.state == "queued":
                s.state = "skipped"
        stage.state, stage.started_at, stage._t0 = "running", _now(), self.clock()
        self.current = stage
        self.write()

    def _finish_current(self) -> None:
        cur = self.current
        if cur is None:
            return
        cur.state, cur.finished_at, cur.fraction = "done", _now(), 1.0
        cur.wall_s = self.clock() - (cur._t0 if cur._t0 is not None else self.t0)
        self.current = None
        self.write()
        if self.on_stage_end is not None:
            self.on_stage_end(cur)

    def close(self, state: str) -> None:
        """The pipeline ended (``done``, ``failed`` or ``cancelled``): the running stage takes that state (done
        also runs its ``on_stage_end``); stages never reached are ``skipped`` (done) or stay ``queued``."""
        if state == "done":
            self._finish_current()
            for s in self.stages:
                if s.state == "queued":
                    s.state = "skipped"
        elif self.current is not None:
            cur = self.current
            cur.state, cur.finished_at = state, _now()
            cur.wall_s = self.clock() - (cur._t0 if cur._t0 is not None else self.t0)
            self.current = None
        self.state = state
        self.write()

    # ----------------------------------------------------------------------------------- the ETA

    def eta(self) -> float | None:
        """Seconds left (see the module docstring), or None while there is nothing to measure a rate by."""
        done = [s for s in self.stages if s.state == "done" and s.wall_s is not None]
        cur = self.current
        if not done or cur is None or cur._t0 is None:
            return None
        cur_elapsed = self.clock() - cur._t0
        if cur.work > 0 and cur.fraction < 0.05:
            return None
        rest = cur_elapsed * (1 - cur.fraction) / cur.fraction if cur.fraction > 0 else 0.0
        by_group: dict[str, tuple[float, float]] = {}
        for s in done:
            w, t = by_group.get(s.group, (0.0, 0.0))
            by_group[s.group] = (w + s.work, t + (s.wall_s or 0.0))
        if cur.fraction > 0 and cur.work > 0:  # the running stage counts for its group
            w, t = by_group.get(cur.group, (0.0, 0.0))
            by_group[cur.group] = (w + cur.work * cur.fraction, t + cur_elapsed)
        span_done = sum(s.hi - s.lo for s in done) + (cur.hi - cur.lo) * cur.fraction
        overall = (self.clock() - self.t0) / span_done if span_done > 0 else None
        for s in self.stages:
            if s.state != "queued":
                continue
            w, t = by_group.get(s.group, (0.0, 0.0))
            if w > 0:
                rest += s.work * t / w
            elif overall is not None:
                rest += (s.hi - s.lo) * overall
            else:
                return None
        return rest

    # ------------------------------------------------------------------------------------ output

    def snapshot(self) -> dict[str, Any]:
        stages = []
        for s in self.stages:
            d = asdict(s)
            d.pop("_t0", None)
            stages.append(d)
        return {"state": self.state, "updated_at": _now(), "stages": stages, "recent": list(self.recent)}

    def write(self) -> None:
        """``stages.json``, replaced atomically (a reader never sees half a file)."""
        self._written = self.clock()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_suffix(".json.tmp")
            tmp.write_text(json.dumps(self.snapshot(), indent=1))
            os.replace(tmp, self.path)
        except OSError:
            pass  # the board is for people; a full disk must not fail the pipeline
