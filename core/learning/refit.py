"""Online refit of N_err while the robot runs, with a validation gate (beyond the paper; issue #17).

The pieces, in the order the data flows:

- :class:`RollingBuffer`: the measured steps of the running session (one row per control step: time s, measured
  state (8,), command (4,) kPa) streamed in by the runner (``RunControl.add_row_sink``); it keeps the newest
  ``RefitConfig.window_s`` and hands a snapshot out as a 50 Hz :class:`~core.data.format.Run`. Appending is all
  the control loop does.
- :func:`refit_error`: a candidate N_err, **warm-started** from the current one (its weights and normalisation),
  trained by the same rollout loss and loop as Algorithm 2 (:func:`core.learning.train.fit`) on the recent
  window (all but its newest ``holdout_s``) plus a replay of the original training runs (``replay_ratio`` × the
  recent data's length, drawn with the request's seed), N_sim frozen; ``RefitConfig.trainable``
  ``"last_layer"`` trains only N_err's output layer (the rest of N_err frozen too); ``RefitConfig.step_size``
  s < 1 takes the candidate only part of the way, θ_current + s (θ_refit − θ_current) (weight interpolation).
- :func:`gate`: the **validation gate**. The open-loop 2 s angle MAE (:func:`core.learning.evaluate.
  rollout_angle_mae`, measured states) of the candidate and the current model on the held-out newest
  ``holdout_s`` of data, and on the original validation runs. Accepted only if the candidate beats the current
  model on the recent data by ``margin`` (relative) **and** its error on the original validation set is at most
  ``original_bound`` × the *first* model's (so a chain of swaps cannot walk away from the robot it was trained on).
- :class:`RefitWorker`: refit and gate in **another process** (``multiprocessing`` with ``spawn``; one worker,
  one thread): the control process only snapshots the buffer, sends it, and swaps an accepted model in.
- :class:`OnlineAdapter`: the schedule. Every ``every_s`` of plant time (once ``min_data_s`` is buffered) it
  sends a request; when the answer comes it records the candidate and the gate decision as an event
  (``RunControl.record_event("refit", ...)``) and, if accepted, hot-swaps it (``RunControl.swap_model``: between
  two controller steps, warm start kept).
- **Settled swaps** (``RefitConfig.swap_settled_s`` = s, off by default): an accepted candidate waits for the
  first step at which the run's reference has held still over the last s and holds over the next s/2 (at most
  ``every_s``), so that no model is swapped in during a transient (docs/learning.md, 24 Dec: every swap over the
  swap goal's margin was swapped in as a new reference step began).
- **Probation** (``RefitConfig.probation``, off by default: measured no better, docs/learning.md): the gate judges a candidate on data it was not trained
  on, but measured under another model's control. So after a swap the next request waits until ``holdout_s`` of
  data were measured under the new model, and carries the model it replaced: the worker first compares the two
  on those newest data (the gate's open-loop 2 s error); if the replaced model is better by ``margin``, the
  answer is a **rollback** — the refit then starts from the replaced model and is gated against it, and the
  adapter swaps the candidate in if it passes, else the replaced model back.
- **Recheck** (``RefitConfig.recheck_bound`` = b, 1 by default since 25 Dec 2026; None: off): a candidate the gate accepted is scored once
  more, just before its swap, on the steps measured since its request (under the current model's control, in
  neither model's training or hold-out data; the gate's measure, in the worker): it is swapped in only if its
  error there is at most b × the current model's (docs/learning.md, 25 Dec: the failing swaps' candidates of the
  default refit scored 1.006–1.60 × there; with b = 1 the after-drift error fell in 4 of 6 runs and no swap was
  over the swap goal's margin over the next 2 s). ``latency_s`` = L (simulated runs): the answer takes effect exactly L s
  of plant time after its request (plant time stands still while the worker is slower: a reproducible run);
  None (real time): whenever it arrives, and the loop never waits.

Units: s, rad, kPa; the model step is 0.02 s (:data:`core.state.DT_MODEL`).
"""

from __future__ import annotations

import copy
import multiprocessing as mp
import os
import threading
import time
from collections import deque
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, StrictInt, model_validator

from core.data.format import Run
from core.learning.config import Stage, TrainConfig
from core.state import DT_MODEL

#: The gate's horizon: the paper's open-loop 2 s angle error.
GATE_HORIZON_S = 2.0


class RefitConfig(BaseModel):
    """How and when N_err is refit online, and the gate (module docstring). Units: s.

    The defaults are the best refit measured on the quick preset's adaptation experiment (docs/learning.md: replay
    0.25 of the original data, a 25 s window, 4 epochs per stage, half-way candidates, the recheck at b = 1); the adaptation experiment's
    ``DEFAULT_REFIT`` is ``RefitConfig()`` (until 25 Dec 2026, 00:02 UTC, these defaults were an earlier, untuned refit)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    window_s: float = Field(25.0, gt=0, le=3600, description="Recent data kept for a refit (s)")
    holdout_s: float = Field(5.0, ge=2.5, le=600, description="Newest data held out for the gate (s)")
    min_data_s: float = Field(10.0, gt=0, le=3600, description="Data buffered before the first refit (s)")
    every_s: float = Field(5.0, gt=0, le=3600, description="Plant time between two refit requests (s)")
    latency_s: float | None = Field(
        3.0, ge=0, le=600, description="Simulated runs: plant time from request to swap (s); None: on arrival"
    )
    replay_ratio: float = Field(0.25, ge=0, le=10, description="Replayed original data per recent data")
    stages: tuple[Stage, ...] = Field(
        (Stage(horizon=5, epochs=4), Stage(horizon=10, epochs=4), Stage(horizon=20, epochs=4)),
        min_length=1,
        max_length=4,
    )
    lr: float = Field(2e-3, gt=0, le=1)
    batch_size: StrictInt = Field(128, ge=1, le=4096)
    windows_per_epoch: StrictInt = Field(3072, ge=16, le=100_000)
    patience: StrictInt = Field(
        2, ge=1, le=100, description="Epochs without a better validation loss per stage"
    )
    margin: float = Field(0.05, ge=0, lt=1, description="Required relative gain on the recent held-out data")
    original_bound: float = Field(
        3.0, ge=1, le=100, description="Largest error on the original validation set, × the first model's"
    )
    seed: StrictInt = Field(0, ge=0, le=2**31 - 1, description="Seed of the replay draws and the training")
    trainable: Literal["all", "last_layer"] = Field(
        "all",
        description="What a refit trains of N_err: all its weights, or only its output layer (the features the "
        "offline training learned kept: fewer parameters to fit on a few seconds of closed-loop data)",
    )
    step_size: float = Field(
        0.5,
        gt=0,
        le=1,
        description="The share of the way from the current N_err's weights to the refit ones that a candidate "
        "takes (a linear interpolation of the trained weights, as a model soup of the two; 1: the refit weights)",
    )
    gate_horizon_s: float = Field(
        GATE_HORIZON_S,
        ge=0.02,
        le=10.0,
        description="Open-loop horizon of the gate's angle error (s; every 0.02 s model step of it averaged): 2, "
        "the paper's open-loop measure; the planner's own horizon (T·dt, 0.1 s at the presets) scores the "
        "predictions the controller acts on",
    )
    swap_settled_s: float | None = Field(
        None,
        gt=0,
        le=60,
        description="None: an accepted candidate is swapped in when it is answered; s: it waits for a settled "
        "moment of the reference — held still over the last s and the next s/2 (no model swap inside a transient, "
        "as in bumpless transfer; the adapter needs the run's reference) — but at most every_s; no request is sent "
        "while it waits",
    )
    probation: bool = Field(
        False,
        description="After a swap, the next request waits until holdout_s of data were measured under the new "
        "model; the worker then compares it with the model it replaced on those data (open-loop 2 s, margin): if "
        "the replaced one is better it is swapped back (a rollback) and the refit starts from it",
    )

    recheck_bound: float | None = Field(
        1.0,
        gt=0,
        le=10,
        description="None: no recheck; b: a candidate the gate accepted is scored again, just before its swap, on "
        "the steps measured since its request (the gate's measure; at least gate_horizon_s + 0.5 s of them, waited "
        "for where fewer): swapped in only if its error there is at most b × the current model's",
    )

    @model_validator(mode="after")
    def _enough_data(self) -> RefitConfig:
        # a request is sent once min_data_s is buffered (never more than window_s is), and split_recent needs
        # training data before the newest holdout_s: a config that cannot refit is refused, not run
        if self.min_data_s > self.window_s:
            raise ValueError("min_data_s: must be at most window_s (the buffer never holds more)")
        if self.min_data_s < self.holdout_s + 0.5:
            raise ValueError(
                "min_data_s: must exceed holdout_s by at least 0.5 s (the refit's training part)"
            )
        return self

    def train_config(self, base: TrainConfig | None = None) -> TrainConfig:
        """The TrainConfig of one refit (the base model's training config with this schedule)."""
        from core.learning.config import ERROR_PRESETS

        cfg = base if base is not None else ERROR_PRESETS["quick"]
        return cfg.model_copy(
            update={"stages": self.stages, "lr": self.lr, "lr_decay": 1.0, "batch_size": self.batch_size,
                    "windows_per_epoch": self.windows_per_epoch, "window_stride": 1,
                    "patience": getattr(self, "patience", 2),
                    "val_windows": 64, "zero_init_output": False, "augment": None, "final_eval": False}
        )  # fmt: skip


# ---------------------------------------------------------------------------------------------------- the data
class RollingBuffer:
    """The newest ``window_s`` of measured control steps (thread-safe; appending is O(1)).

    ``control_dt`` (s) must divide the model step 0.02 s; a snapshot is decimated to 0.02 s."""

    def __init__(self, window_s: float, control_dt: float) -> None:
        ratio = DT_MODEL / control_dt
        if abs(ratio - round(ratio)) > 1e-6 or ratio < 1:
            raise ValueError(f"control_dt: {control_dt} s does not divide the model step {DT_MODEL} s")
        self.control_dt = float(control_dt)
        self._rows: deque[tuple[float, np.ndarray, np.ndarray]] = deque(
            maxlen=round(window_s / control_dt) + 1
        )
        self._lock = threading.Lock()
        self.total = 0

    def append(self, t: float, x_meas: np.ndarray, u: np.ndarray) -> None:
        """One control step: plant time t (s), the measured state x (8,) then, the command u (4,) kPa held after."""
        row = (float(t), np.array(x_meas, dtype=float), np.array(u, dtype=float))
        with self._lock:
            self._rows.append(row)
            self.total += 1

    @property
    def seconds(self) -> float:
        """Length of the buffered data (s)."""
        with self._lock:
            return len(self._rows) * self.control_dt

    def snapshot(self, name: str = "recent") -> Run:
        """The buffered steps as one 50 Hz run (t from the session's clock)."""
        with self._lock:
            rows = list(self._rows)
        if len(rows) < 2:
            raise ValueError("buffer: fewer than two steps recorded")
        t = np.array([r[0] for r in rows])
        run = Run(t, np.stack([r[2] for r in rows]), np.stack([r[1] for r in rows]), None, name)
        return run.at_rate(DT_MODEL) if self.control_dt < DT_MODEL * 0.99 else run


def split_recent(run: Run, holdout_s: float) -> tuple[Run, Run]:
    """(training part, held-out newest ``holdout_s``) of a recent run."""
    n_hold = round(holdout_s / DT_MODEL)
    if len(run.t) <= n_hold + 10:
        raise ValueError(
            f"recent: {len(run.t) * DT_MODEL:.1f} s of data, need more than holdout_s = {holdout_s} s"
        )
    cut = len(run.t) - n_hold
    part = lambda lo, hi, nm: Run(run.t[lo:hi], run.u[lo:hi], run.x[lo:hi], None, nm)  # noqa: E731
    return part(0, cut, f"{run.name}[train]"), part(cut, len(run.t), f"{run.name}[holdout]")


def replay_runs(original: list[Run], seconds: float, seed: int, chunk_s: float = 5.0) -> list[Run]:
    """``seconds`` of the original (50 Hz) runs in chunks of ``chunk_s``, drawn with ``seed``."""
    if seconds <= 0 or not original:
        return []
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x2E9A7]))
    n = max(2, round(chunk_s / DT_MODEL))
    out: list[Run] = []
    for i in range(max(1, round(seconds / chunk_s))):
        r = original[int(rng.integers(len(original)))]
        if len(r.t) <= n:
            lo, hi = 0, len(r.t)
        else:
            lo = int(rng.integers(0, len(r.t) - n))
            hi = lo + n
        xt = None if r.x_true is None else r.x_true[lo:hi]
        out.append(Run(r.t[lo:hi], r.u[lo:hi], r.x[lo:hi], xt, f"replay_{i}"))
    return out


# ------------------------------------------------------------------------------------------- refit and the gate
def refit_error(
    current: Any,
    train_runs: list[Run],
    cfg: RefitConfig,
    *,
    seed: int,
    base_config: TrainConfig | None = None,
) -> tuple[Any, dict[str, Any]]:
    """A candidate: ``current`` (a StepModel with an N_err) copied and its N_err trained further on ``train_runs``
    (50 Hz, measured states): all its weights, or only its output layer (``cfg.trainable``). Returns (candidate in
    eval mode, training info: epochs, seconds, loss)."""
    from core.learning.data import WindowSet, split_runs
    from core.learning.networks import StepModel, last_layer
    from core.learning.train import fit

    if not isinstance(current, StepModel) or current.err is None:
        raise ValueError("model: online refit needs a learned model with an error network (N_err)")
    tc = cfg.train_config(base_config)
    model = copy.deepcopy(current).cpu()
    model.freeze_base = True
    if model.sim is not None:
        for p in model.sim.parameters():
            p.requires_grad_(False)
    err = model.err
    assert err is not None
    trained = list(err.parameters()) if cfg.trainable == "all" else list(last_layer(err).parameters())
    for p in err.parameters():
        p.requires_grad_(False)
    for p in trained:
        p.requires_grad_(True)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    sp = split_runs(train_runs, 0.15, mode="blocks", seed=seed, blocks_per_run=4)
    t0 = time.perf_counter()
    history, speed = fit(model, trained, WindowSet(sp.train), WindowSet(sp.val), tc, rng,
                         torch.device("cpu"), None)  # fmt: skip
    if cfg.step_size < 1.0:
        # part of the way only: θ = θ_current + s (θ_refit − θ_current), for the trained weights
        with torch.no_grad():
            start = dict(current.err.named_parameters())
            for name, p in err.named_parameters():
                if p.requires_grad:
                    p.lerp_(start[name].detach().to(p.device, p.dtype), 1.0 - cfg.step_size)
    model.eval()
    info = {"epochs": len(history), "train_seconds": time.perf_counter() - t0,
            "val_loss": history[-1].get("best_val_loss", history[-1]["val_loss"]) if history else None,
            "sample_steps": speed["train_sample_steps"]}  # fmt: skip
    return model, info


@dataclass
class GateDecision:
    """The gate's verdict on one candidate: errors are open-loop 2 s angle MAE (rad) on measured states."""

    accepted: bool
    reason: str
    candidate_recent: float
    current_recent: float
    candidate_original: float
    current_original: float
    original_bound: float
    margin: float

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def gate_error(model: Any, runs: list[Run], horizon_s: float = GATE_HORIZON_S) -> float:
    """The gate's measure: open-loop angle MAE over ``horizon_s`` (rad, measured states) on ``runs``, from every
    min(10, n)-th start for a horizon of n model steps."""
    from core.learning.evaluate import rollout_angle_mae

    if not runs:
        return float("nan")
    stride = max(1, min(10, round(horizon_s / DT_MODEL)))
    return rollout_angle_mae(model, runs, horizon_s, truth=False, stride=stride)


def gate(
    candidate: Any, current: Any, holdout: list[Run], original_val: list[Run], cfg: RefitConfig,
    first_original: float | None = None,
) -> GateDecision:  # fmt: skip
    """The validation gate (module docstring). ``first_original``: the first model's error on ``original_val``
    (default: the current model's)."""
    h = cfg.gate_horizon_s
    c_rec, k_rec = gate_error(candidate, holdout, h), gate_error(current, holdout, h)
    c_org, k_org = gate_error(candidate, original_val, h), gate_error(current, original_val, h)
    ref = k_org if first_original is None else first_original
    bound = cfg.original_bound * ref if np.isfinite(ref) else float("inf")
    better = c_rec <= (1.0 - cfg.margin) * k_rec
    kept = not np.isfinite(c_org) or c_org <= bound
    if better and kept:
        reason = "accepted"
    elif not better:
        reason = f"recent error {c_rec:.4f} is not {100 * cfg.margin:.0f} % below the current {k_rec:.4f}"
    else:
        reason = f"original-set error {c_org:.4f} exceeds the bound {bound:.4f}"
    return GateDecision(better and kept, reason, c_rec, k_rec, c_org, k_org, bound, cfg.margin)


@dataclass
class RefitRequest:
    """What the worker gets: the current model, the recent 50 Hz run, the plant time and a request number."""

    number: int
    t_request: float
    model: Any
    recent: Run
    seed: int
    #: on probation: the model ``model`` replaced (the newest holdout_s of ``recent`` ran under ``model``)
    previous: Any = None


@dataclass
class RefitAnswer:
    """What the worker sends back: the candidate, the gate's decision, and where and how long it ran."""

    number: int
    t_request: float
    candidate: Any
    decision: GateDecision
    info: dict[str, Any] = field(default_factory=dict)
    pid: int = 0
    #: the probation's verdict: the model on probation was worse than the one it replaced (refit from that one)
    rollback: bool = False
    #: the probation's errors (open-loop 2 s, rad, on the newest holdout_s): {"current", "previous"}; None: none
    probation: dict[str, float] | None = None


_WORKER: dict[str, Any] = {}


#: The refit worker's scheduling niceness when answers are taken on arrival (``latency_s`` None: real time, a
#: robot): below the control loop's, so that a refit competing for the cores yields them to the planner and the
#: plant's process (a design choice, not measured against niceness 0; at 10, a quick-preset adaptation run on 2
#: cores had plan age p99 43–63 ms against 25–38 ms without a refit, docs/learning.md). Simulated runs keep 0:
#: their plant waits for the worker anyway.
REALTIME_WORKER_NICE = 10


def _worker_init(original_train: list[Run], original_val: list[Run], cfg: RefitConfig,
                 base_config: TrainConfig | None, first_original: float | None) -> None:  # fmt: skip
    torch.set_num_threads(1)
    if cfg.latency_s is None:
        os.nice(REALTIME_WORKER_NICE)
    _WORKER.update(train=original_train, val=original_val, cfg=cfg, base_config=base_config,
                   first_original=first_original)  # fmt: skip


def run_refit(req: RefitRequest) -> RefitAnswer:
    """One refit and its gate (in the worker process; callable in-process for tests)."""
    cfg: RefitConfig = _WORKER["cfg"]
    t0 = time.perf_counter()
    train_part, holdout = split_recent(req.recent, cfg.holdout_s)
    base, rollback, probation = req.model, False, None
    if req.previous is not None:  # probation: the newest data ran under req.model, unseen by both models
        now_err, prev_err = (gate_error(m, [holdout], cfg.gate_horizon_s) for m in (req.model, req.previous))
        probation = {"current": now_err, "previous": prev_err}
        rollback = bool(prev_err <= (1.0 - cfg.margin) * now_err)
        if rollback:
            base = req.previous
    recent_s = len(train_part.t) * DT_MODEL
    replay = replay_runs(_WORKER["train"], cfg.replay_ratio * recent_s, req.seed)
    cand, info = refit_error(
        base, [train_part, *replay], cfg, seed=req.seed, base_config=_WORKER["base_config"]
    )
    dec = gate(cand, base, [holdout], _WORKER["val"], cfg, _WORKER["first_original"])
    info.update(recent_s=recent_s, replay_s=sum(len(r.t) for r in replay) * DT_MODEL,
                holdout_s=len(holdout.t) * DT_MODEL, seconds=time.perf_counter() - t0)  # fmt: skip
    return RefitAnswer(req.number, req.t_request, cand, dec, info, os.getpid(), rollback, probation)


@dataclass
class RecheckRequest:
    """A gate-accepted candidate and the current model, scored on the steps measured since the refit's request."""

    candidate: Any
    current: Any
    fresh: Run


def run_recheck(req: RecheckRequest) -> dict[str, float]:
    """The recheck's errors (the gate's measure, rad): {"candidate", "current", "seconds"} (in the worker)."""
    h = _WORKER["cfg"].gate_horizon_s
    return {
        "candidate": gate_error(req.candidate, [req.fresh], h),
        "current": gate_error(req.current, [req.fresh], h),
        "seconds": len(req.fresh.t) * DT_MODEL,
    }


def _worker_pid() -> int:
    return os.getpid()


class RefitWorker:
    """Refits and gates in one separate process (``spawn``), never in the caller's (the control process).

    original_train / original_val: the original N_err's training and validation runs (50 Hz views) for the replay
    and the gate; first_original: the first model's error on original_val (None: measured by the gate each time
    against the current model).

    The process is started, and its initializer run, **here**, before any run starts: a process pool spawns its
    worker at the first submit, on the submitting thread, which then waits for the child to start (it is sent the
    original runs) — in a real-time smoke run on 25 Dec 2026 no row for 1.8 s and 100 skipped control ticks at the
    first refit request. ``pid``: the worker process's. With ``cfg.latency_s`` None (real time) it runs at niceness
    :data:`REALTIME_WORKER_NICE`, below the control loop."""

    def __init__(self, original_train: list[Run], original_val: list[Run], cfg: RefitConfig, *,
                 base_config: TrainConfig | None = None, first_original: float | None = None) -> None:  # fmt: skip
        self.cfg = cfg
        self._pool = ProcessPoolExecutor(
            max_workers=1, mp_context=mp.get_context("spawn"), initializer=_worker_init,
            initargs=(original_train, original_val, cfg, base_config, first_original),
        )  # fmt: skip
        self.pid: int = self._pool.submit(_worker_pid).result()

    def submit(self, req: RefitRequest) -> Future[RefitAnswer]:
        return self._pool.submit(run_refit, req)

    def submit_recheck(self, req: RecheckRequest) -> Future[dict[str, float]]:
        return self._pool.submit(run_recheck, req)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def first_original_error(model: Any, original_val: list[Run], horizon_s: float = GATE_HORIZON_S) -> float:
    """The first model's gate error (:func:`gate_error`: open-loop angle MAE over ``horizon_s``, rad, measured
    states) on the original validation runs."""
    return gate_error(model, original_val, horizon_s)


def _entry(ans: RefitAnswer, decision: dict[str, Any], rel: float) -> dict[str, Any]:
    """One answered request's history entry, answered at run time ``rel`` (s), with its final ``decision``."""
    return {"number": ans.number, "t_request": ans.t_request, "t_answer": rel, "decision": decision,
            "info": ans.info, "pid": ans.pid, "rollback": ans.rollback, "probation": ans.probation}  # fmt: skip


# -------------------------------------------------------------------------------------------------- the schedule
class OnlineAdapter:
    """Feeds the buffer from the runner's rows, asks the worker for refits, records and swaps (module docstring).

    control: the run's :class:`~core.experiments.control.RunControl`; model: the model the run starts with;
    on_answer: called on the loop's thread with (the history entry, the candidate) after each answer was recorded
    and, if accepted, queued for the swap (keep it O(1): e.g. hand an accepted candidate to a recorder thread);
    on_follow: called on the loop's thread with the entry of :attr:`followed` when the adapter takes up a swap it
    did not ask for; reference: the run's :class:`~core.experiments.references.Reference` (run time, the rows'
    ``t``), needed for ``cfg.swap_settled_s``.

    A model swapped in by anyone else (an operator's hot swap over the API or the live view) is followed: from
    the first row it ran, the next refit starts from, and is gated against, that model (a ``followed`` event and
    entry), and a refit already under way from the model it replaced is answered but never swapped in (its
    decision ``superseded``): the run does not go back behind the operator's choice."""

    def __init__(
        self,
        control: Any,
        model: Any,
        worker: RefitWorker,
        cfg: RefitConfig,
        control_dt: float,
        on_answer: Any = None,
        on_follow: Any = None,
        reference: Any = None,
    ) -> None:
        if cfg.swap_settled_s is not None and reference is None:
            raise ValueError("reference: swap_settled_s needs the run's reference (when it holds still)")
        self.control, self.model, self.worker, self.cfg = control, model, worker, cfg
        self.on_answer, self.on_follow, self.reference = on_answer, on_follow, reference
        #: an accepted candidate waiting for a settled moment (swap_settled_s): (history entry, answer, replaced)
        self._deferred: tuple[dict[str, Any], RefitAnswer, Any] | None = None
        self._own: set[int] = set()  # the model versions of this adapter's own swaps
        self._seen = 0
        #: One dict per swap by someone else that the adapter took up: t, model_version, source, model label, ….
        self.followed: list[dict[str, Any]] = []
        self.buffer = RollingBuffer(cfg.window_s, control_dt)
        self._pending: tuple[RefitRequest, Future[RefitAnswer]] | None = None
        #: a gate-accepted candidate in its recheck (recheck_bound): (request, answer, the recheck's future or None
        #: while fewer than gate_horizon_s + 0.5 s were measured since the request)
        self._recheck: tuple[RefitRequest, RefitAnswer, Future[dict[str, float]] | None] | None = None
        #: on probation: the model the current one replaced (sent with the next request, then forgotten)
        self._previous: Any = None
        self._t0: float | None = None
        self._rel = 0.0  # the newest row's run time (s)
        self._next_t = cfg.min_data_s
        self._n = 0
        #: One dict per answered request: number, request and answer plant time, decision, info, pid, swap version.
        self.history: list[dict[str, Any]] = []
        self.candidates: list[Any] = []
        self.waited_s = 0.0

    def on_row(self, t: float, x_meas: np.ndarray, u: np.ndarray, truth: np.ndarray | None = None) -> None:
        """The runner's row sink: buffer the step, collect a due answer, send a due request."""
        if self._t0 is None:
            self._t0 = float(t)
        rel = float(t) - self._t0
        self._rel = rel
        self.buffer.append(t, x_meas, u)
        if self.control.model_version != self._seen:
            self._follow(rel)
        if self._deferred is not None:
            self._settle(float(t), rel)
        if self._pending is not None:
            req, fut = self._pending
            due = self.cfg.latency_s is not None and rel >= req.t_request + self.cfg.latency_s - 1e-9
            if due and not fut.done():
                w0 = time.perf_counter()
                fut.exception()  # simulated time: the plant waits for the worker (reproducible)
                self.waited_s += time.perf_counter() - w0
            if fut.done() and (self.cfg.latency_s is None or due):
                self._pending = None
                exc = fut.exception()
                if (
                    exc is not None
                ):  # the refit failed in the worker: recorded, the run goes on with its model
                    self._failed(req, f"the refit failed in the worker: {exc}", rel)
                else:
                    self._take(req, fut.result(), rel, self.buffer.total - 1)
        if self._recheck is not None:
            self._rechecking(rel)
        if (
            self._pending is None
            and self._deferred is None
            and self._recheck is None
            and rel >= self._next_t - 1e-9
            and self.buffer.seconds >= self.cfg.min_data_s
        ):
            self._n += 1
            req = RefitRequest(self._n, rel, self.model, self.buffer.snapshot(f"recent_{self._n}"),
                               self.cfg.seed + self._n, self._previous)  # fmt: skip
            self._previous = None
            self._pending = (req, self.worker.submit(req))
            self._next_t = rel + self.cfg.every_s

    def _rechecking(self, rel: float) -> None:
        """Send the recheck once enough was measured since the request; take the answer once it is back (simulated
        time, ``latency_s`` set: at once, the plant waiting for the worker)."""
        assert self._recheck is not None
        req, ans, fut = self._recheck
        need_s = self.cfg.gate_horizon_s + 0.5 - 1e-9
        if fut is None:
            if rel - req.t_request < need_s:
                return
            run = self.buffer.snapshot(f"since_request_{req.number}")
            keep = run.t >= float(self._t0 or 0.0) + req.t_request - 1e-9
            if int(keep.sum()) * DT_MODEL < need_s:  # real time: skipped ticks left fewer steps than seconds
                return
            fresh = Run(run.t[keep], run.u[keep], run.x[keep], None, run.name)
            fut = self.worker.submit_recheck(RecheckRequest(ans.candidate, self.model, fresh))
            self._recheck = (req, ans, fut)
        if self.cfg.latency_s is not None and not fut.done():
            w0 = time.perf_counter()
            fut.exception()  # waits
            self.waited_s += time.perf_counter() - w0
        if fut.done():
            self._recheck = None
            exc = fut.exception()
            if exc is not None:  # the recheck failed in the worker: the candidate is not swapped in
                decision = ans.decision.to_dict()
                decision.update(
                    accepted=False, gate_accepted=True, reason=f"the recheck failed in the worker: {exc}"
                )
                rec = _entry(ans, decision, rel)
                self.control.record_event("refit", step=self.buffer.total - 1, t=rel, candidate=ans.number,
                                          accepted=False, reason=decision["reason"], t_request=ans.t_request,
                                          pid=ans.pid)  # fmt: skip
                self.candidates.append(ans.candidate)
                self.history.append(rec)
                return
            self._take(req, ans, rel, self.buffer.total - 1, recheck=fut.result())

    def _failed(self, req: RefitRequest, reason: str, rel: float) -> None:
        """A refit that raised in the worker: a rejected history entry and ``refit`` event (the errors NaN, no
        candidate), and the run goes on with its model."""
        nan = float("nan")
        decision = {"accepted": False, "reason": reason, "candidate_recent": nan, "current_recent": nan,
                    "candidate_original": nan, "current_original": nan, "original_bound": nan,
                    "margin": self.cfg.margin}  # fmt: skip
        self.control.record_event("refit", step=self.buffer.total - 1, t=rel, candidate=req.number, accepted=False,
                                  reason=reason, t_request=req.t_request)  # fmt: skip
        self.candidates.append(None)
        self.history.append({"number": req.number, "t_request": req.t_request, "t_answer": rel, "decision": decision,
                             "info": {}, "pid": None, "rollback": False, "probation": None, "failed": True})  # fmt: skip

    def _follow(self, rel: float) -> None:
        """Take up the model the steps run with now if this adapter did not swap it in (class docstring)."""
        model, version, info = self.control.current_model()
        self._seen = version
        if version in self._own or model is None or model is self.model:
            return
        self.model, self._previous = model, None
        entry = {"t": rel, "model_version": version, **info}
        self.followed.append(entry)
        self.control.record_event("followed", step=self.buffer.total - 1, t=rel,
                                  **{k: v for k, v in entry.items() if k not in ("t", "model_version")})  # fmt: skip
        if self.on_follow is not None:
            self.on_follow(entry)
        if self._deferred is not None:  # a candidate refit from the model just replaced: never swapped in
            rec = self._deferred[0]
            rec["decision"].update(accepted=False, gate_accepted=True,
                                   reason=f"superseded while it waited for a settled moment: the run's model "
                                          f"changed to version {version}")  # fmt: skip
            rec["superseded"], self._deferred = True, None

    def settled(self, t: float) -> bool:
        """Whether the reference held still over [t − s, t + s/2] (s = ``cfg.swap_settled_s``; run time t, s)."""
        s = float(self.cfg.swap_settled_s or 0.0)
        ts = t + np.arange(-s, s / 2 + 1e-9, DT_MODEL)
        q = np.asarray(self.reference.angles(ts), dtype=float)
        return bool(np.ptp(q, axis=0).max() <= 1e-9)

    def _settle(self, t: float, rel: float) -> None:
        """Swap the waiting candidate in once the reference is settled, or once it waited ``every_s``."""
        assert self._deferred is not None
        rec, ans, replaced = self._deferred
        waited = rel - rec["t_answer"]
        is_settled = self.settled(t)
        if not is_settled and waited < self.cfg.every_s - 1e-9:
            return
        self._deferred = None
        rec.update(t_swap=rel, deferred_s=waited, settled=is_settled)
        self._swap_in(rec, ans, replaced, rel)
        self._next_t = max(self._next_t, rel)

    def _swap_in(self, rec: dict[str, Any], ans: RefitAnswer, replaced: Any, rel: float) -> None:
        rec["model_version"] = self.control.swap_model(
            ans.candidate, label=f"refit {ans.number}", source="refit", candidate=ans.number,
            t_request=ans.t_request, rollback=ans.rollback,
        )  # fmt: skip
        self._own.add(rec["model_version"])
        self.model = ans.candidate
        if self.cfg.probation:  # on probation: the next request once holdout_s ran under it
            self._previous = replaced
            self._next_t = max(self._next_t, rel + self.cfg.holdout_s)

    def _take(
        self,
        req: RefitRequest,
        ans: RefitAnswer,
        rel: float,
        step: int,
        recheck: dict[str, float] | None = None,
    ) -> None:
        decision = ans.decision.to_dict()
        superseded = req.model is not self.model  # the run's model changed while this candidate was refit
        if (not superseded and ans.decision.accepted and self.cfg.recheck_bound is not None
                and recheck is None):  # fmt: skip
            self._recheck = (req, ans, None)  # scored again on the steps since the request, then taken
            self._rechecking(rel)
            return
        if superseded:
            decision.update(accepted=False, gate_accepted=ans.decision.accepted,
                            reason=f"superseded: the run's model changed to version {self._seen} during the refit "
                                   f"(gate: {ans.decision.reason})")  # fmt: skip
        elif recheck is not None:
            b = float(self.cfg.recheck_bound or 0.0)
            passed = bool(recheck["candidate"] <= b * recheck["current"])
            recheck = {**recheck, "bound": b, "passed": passed}
            if not passed:
                decision.update(accepted=False, gate_accepted=True,
                                reason=f"recheck: error {recheck['candidate']:.4f} on the {recheck['seconds']:.1f} s "
                                       f"since the request is over {b:g} × the current model's "
                                       f"{recheck['current']:.4f}")  # fmt: skip
        rec = _entry(ans, decision, rel)
        if recheck is not None:
            rec["recheck"] = recheck
        self.control.record_event("refit", step=step, t=rel, candidate=ans.number, accepted=decision["accepted"],
                                  reason=decision["reason"], t_request=ans.t_request,
                                  recent_error=ans.decision.candidate_recent,
                                  current_recent_error=ans.decision.current_recent,
                                  original_error=ans.decision.candidate_original, pid=ans.pid,
                                  rollback=ans.rollback, probation=ans.probation,
                                  **({} if recheck is None else {"recheck": recheck}))  # fmt: skip
        self.candidates.append(ans.candidate)
        # the candidate was refit from, and gated against, the current model — or after a rollback the one before
        replaced = req.previous if ans.rollback else self.model
        if superseded:
            rec["superseded"] = True
        elif decision["accepted"] and self.cfg.swap_settled_s is not None:
            self._deferred = (rec, ans, replaced)  # swapped in by _settle, from this row on
            self._settle(float(self._t0 or 0.0) + rel, rel)
        elif decision["accepted"]:
            self._swap_in(rec, ans, replaced, rel)
        elif ans.rollback:  # the model on probation did worse than the one it replaced: that one again
            rec["model_version"] = self.control.swap_model(
                replaced, label=f"rollback (refit {ans.number})", source="rollback", candidate=ans.number,
                t_request=ans.t_request, rollback=True,
            )  # fmt: skip
            self._own.add(rec["model_version"])
            self.model = replaced
        self.history.append(rec)
        if self.on_answer is not None:
            self.on_answer(rec, ans.candidate)

    def close(self) -> None:
        if self._deferred is not None:  # the run ended while an accepted candidate waited: never swapped in
            self._deferred[0]["not_swapped"] = "the run ended while it waited for a settled moment"
            self._deferred = None
        if self._recheck is not None:  # the run ended during a recheck: recorded, never swapped in
            _, ans, fut = self._recheck
            if fut is not None:
                fut.cancel()
            decision = ans.decision.to_dict()
            decision.update(accepted=False, gate_accepted=True, reason="the run ended during its recheck")
            self.history.append(
                {**_entry(ans, decision, self._rel), "not_swapped": "the run ended during its recheck"}
            )
            self._recheck = None
        if self._pending is not None:
            self._pending[1].cancel()
        self._pending = None
