"""Hyper-parameter search for the surrogate N_sim, as the paper did it: error under a real-time speed constraint.

Engine-free (no Ray here): the search space, the mapping of a trial's parameters to a :class:`TrainConfig`, the
measured NEMPC generation time and :func:`evaluate_trial`, the objective one trial computes. ``app.jobs.sweep``
runs it on Ray Tune (Optuna search, ASHA scheduler).

Objective: the validation rollout error, ``val_angle_mae_0.5s`` (rad; open-loop 0.5 s rollouts from the true states
of the held-out runs, angles against the true angles), subject to the NEMPC generation time at the target
population (ms, measured with the trained model on this device) not exceeding ``max_generation_ms``. An
infeasible trial scores ``objective + INFEASIBLE_PENALTY``; both numbers are recorded.

Every trial trains for exactly ``EPOCHS_PER_TRIAL`` epochs (patience ≥ epochs, so no stage ends early): the
intermediate metric ``val_loss_per_step`` (the epoch's validation rollout loss divided by the current horizon)
is reported per epoch for the scheduler to prune on; the final report comes at epoch ``EPOCHS_PER_TRIAL + 1``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from core.data.format import Dataset
from core.learning.config import SURROGATE_PRESETS, PaperNetConfig, Stage, TrainConfig
from core.progress import ProgressEvent

#: Rollout curricula (horizon in 0.02 s steps, epochs); all start at horizon 3 and total EPOCHS_PER_TRIAL epochs.
CURRICULA: dict[str, tuple[tuple[int, int], ...]] = {
    "flat": ((3, 4),),
    "ramp": ((3, 2), (6, 2)),
    "steep": ((3, 1), (6, 1), (12, 2)),
}
EPOCHS_PER_TRIAL = 4
INFEASIBLE_PENALTY = 1000.0

#: The search space: name → ("choice", options) | ("loguniform", low, high) | ("uniform", low, high).
SEARCH_SPACE: dict[str, tuple[Any, ...]] = {
    "hidden": ("choice", [16, 32, 64]),
    "depth": ("choice", [1, 2]),
    "lr": ("loguniform", 5e-4, 5e-3),
    "dropout": ("uniform", 0.0, 0.3),
    "curriculum": ("choice", sorted(CURRICULA)),
}


def trial_config(params: dict[str, Any], base: str | TrainConfig = "smoke") -> TrainConfig:
    """The TrainConfig of one trial: N_x and N_u ``hidden`` wide, N_out 2·``hidden``, ``depth`` layers each."""
    cfg = SURROGATE_PRESETS[base] if isinstance(base, str) else base
    hidden, depth = int(params["hidden"]), int(params["depth"])
    curriculum = CURRICULA[str(params["curriculum"])]
    net = PaperNetConfig(
        x_hidden=hidden,
        x_layers=depth,
        u_hidden=hidden,
        u_layers=depth,
        out_hidden=2 * hidden,
        out_layers=depth,
        dropout=float(params["dropout"]),
    )
    return cfg.model_copy(
        update={
            "name": "sweep-trial",
            "net": net,
            "lr": float(params["lr"]),
            "stages": tuple(Stage(horizon=h, epochs=e) for h, e in curriculum),
            "patience": EPOCHS_PER_TRIAL,
        }
    )


def generation_time_ms(model: Any, population: int, *, steps: int = 5, device: str = "cpu") -> float:
    """Median wall time (ms) of one NEMPC generation at ``population`` with ``model`` (after one warm-up)."""
    from core.control.config import NEMPCConfig
    from core.control.nempc import NEMPC
    from core.state import default_x0

    ctl = NEMPC(model, NEMPCConfig(population=population), device)
    x = np.asarray(default_x0(), dtype=np.float64)
    goal = np.zeros(8)
    ctl.reset(x)
    ctl.step(x, goal)
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        ctl.step(x, goal)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


@dataclass
class TrialOutcome:
    """One trial: the trained model, its recorded metrics (incl. ``objective``) and per-epoch history."""

    model: Any
    metrics: dict[str, Any]
    history: list[dict[str, Any]]
    metadata: dict[str, Any] = field(default_factory=dict)


def evaluate_trial(
    dataset: Dataset,
    params: dict[str, Any],
    *,
    base: str | TrainConfig = "smoke",
    seed: int = 0,
    population: int = 1500,
    max_generation_ms: float = 10.0,
    device: str = "cpu",
    on_epoch: Callable[[int, dict[str, float]], None] | None = None,
) -> TrialOutcome:
    """Train one trial and score it. ``on_epoch(epoch, {"val_loss", "val_loss_per_step", "horizon"})`` is
    called after each validated epoch (epochs count from 1); it may raise to stop the trial."""
    from core.learning.train import train_surrogate

    cfg = trial_config(params, base)
    stage_of_epoch = [s.horizon for s in cfg.stages for _ in range(s.epochs)]
    seen: set[int] = set()

    def progress(ev: ProgressEvent) -> None:
        m = ev.metrics
        if on_epoch is None or "val_loss" not in m or "validated" not in ev.message:
            return
        epoch = int(m.get("epoch", 0))
        if epoch in seen or epoch < 1:
            return
        seen.add(epoch)
        horizon = stage_of_epoch[min(epoch, len(stage_of_epoch)) - 1]
        val = float(m["val_loss"])
        on_epoch(epoch, {"val_loss": val, "val_loss_per_step": val / horizon, "horizon": float(horizon)})

    torch_threads = torch.get_num_threads()
    result = train_surrogate(dataset, preset=cfg, seed=seed, device=device, progress=progress)
    gen_ms = generation_time_ms(result.model, population, device=device)
    torch.set_num_threads(torch_threads)
    error = float(result.metrics.get("val_angle_mae_0.5s", float("nan")))
    feasible = gen_ms <= max_generation_ms
    metrics = {
        **{k: v for k, v in result.metrics.items() if isinstance(v, int | float | bool)},
        "val_rollout_error": error,
        "generation_ms": gen_ms,
        "population": population,
        "max_generation_ms": max_generation_ms,
        "feasible": feasible,
        "objective": error if feasible else error + INFEASIBLE_PENALTY,
    }
    meta = {**result.metadata, "metrics": metrics, "history": result.history, "sweep_params": dict(params)}
    return TrialOutcome(result.model, metrics, result.history, meta)
