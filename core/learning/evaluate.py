"""Open-loop evaluation of one-step models (the paper's section 2.5, Figures 4–7).

Every model is rolled out from the same initial states under the same commands as the recorded runs (50 Hz
views), and scored against the runs' true states (``truth=True``, where the run has a ground truth) or the
measured ones. Batched over all windows of all runs at once.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from core.data.format import Run
from core.learning.networks import rollout_step
from core.state import ANGLES, DT_MODEL, N_STATE, PRESSURES, STATE_NAMES, STATE_UNITS


def _view(run: Run) -> Run:
    return run.at_rate(DT_MODEL) if run.dt > 0 and run.dt < DT_MODEL * 0.99 else run


def _series(run: Run, truth: bool) -> np.ndarray:
    return run.x_true if truth and run.x_true is not None else run.x


def windows(
    runs: list[Run], n_steps: int, *, truth: bool = True, stride: int | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Evaluation windows of the 50 Hz views of ``runs``.

    Returns x0 (W, 8), u (W, n, 4) and the reference states x_1..x_n (W, n, 8); windows start every ``stride``
    steps (default n // 2, at least 1) and lie inside one run.
    """
    x0, u, ref, _ = windows_with_past(runs, n_steps, 1, truth=truth, stride=stride)
    return x0, u, ref


def windows_with_past(
    runs: list[Run], n_steps: int, history: int, *, truth: bool = True, stride: int | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`windows` plus each window's k − 1 previous states ``past`` (W, k−1, 8), oldest first, from the
    same run and series (true or measured, as the window). The windows are the same for every k, so models of
    different history are scored on the same starts; where a window starts less than k − 1 steps into its run,
    the run's first state fills the missing slots (a robot at rest before the run)."""
    stride = stride or max(1, n_steps // 2)
    x0s, us, refs, pasts = [], [], [], []
    for r in map(_view, runs):
        xs = _series(r, truth)
        starts = np.arange(0, len(r.t) - n_steps, stride)
        if len(starts) == 0:
            continue
        ii = starts[:, None] + np.arange(n_steps + 1)
        x0s.append(xs[starts])
        us.append(r.u[ii[:, :n_steps]])
        refs.append(xs[ii[:, 1:]])
        pasts.append(xs[np.maximum(starts[:, None] + np.arange(1 - history, 0), 0)])
    if not x0s:
        raise ValueError(f"runs: no run is longer than {n_steps} steps of {DT_MODEL} s")
    f32 = torch.float32
    x0 = torch.as_tensor(np.concatenate(x0s), dtype=f32)
    return (
        x0,
        torch.as_tensor(np.concatenate(us), dtype=f32),
        torch.as_tensor(np.concatenate(refs), dtype=f32),
        torch.as_tensor(np.concatenate(pasts), dtype=f32).reshape(len(x0), history - 1, N_STATE),
    )


def _model_device_dtype(model: Any) -> tuple[torch.device, torch.dtype]:
    if isinstance(model, torch.nn.Module):
        for t in list(model.parameters()) + list(model.buffers()):
            return t.device, t.dtype
    return torch.device("cpu"), torch.float32


def horizon_errors(
    model: Any, runs: list[Run], n_steps: int = 100, *, truth: bool = True, stride: int | None = None
) -> np.ndarray:
    """Mean absolute error of each state (raw units) against the horizon: (n_steps, 8), row i = step i+1.

    A state-history model (``model.history`` = k > 1) starts each window with the run's k − 1 states before it
    (:func:`windows_with_past`); the others see the very same windows."""
    k = int(getattr(model, "history", 1))
    x0, u, ref, past = windows_with_past(runs, n_steps, k, truth=truth, stride=stride)
    dev, dt = _model_device_dtype(model)
    if isinstance(model, torch.nn.Module):
        model.eval()
    past0 = past.to(dev, dt) if k > 1 else None
    pred = rollout_step(model, x0.to(dev, dt), u.to(dev, dt), past0).to("cpu", torch.float32)
    return (pred - ref).abs().mean(0).double().numpy()


def rollout_angle_mae(
    model: Any, runs: list[Run], horizon_s: float, *, truth: bool = True, stride: int | None = None
) -> float:
    """Angle MAE (rad) of open-loop rollouts of ``horizon_s`` from the runs' (true) states, scored against the
    (true) angles: the mean over every step of the horizon, both angles and all windows."""
    n = max(1, round(horizon_s / DT_MODEL))
    err = horizon_errors(model, runs, n, truth=truth, stride=stride)
    return float(err[:, ANGLES].mean())


def summary(model: Any, runs: list[Run], *, truth: bool = True, n_steps: int = 100) -> dict[str, float]:
    """Angle MAE over 0.5 s and 2 s, pressure MAE over 2 s, final-step angle error (all from one rollout)."""
    err = horizon_errors(model, runs, n_steps, truth=truth)
    half = max(1, round(0.5 / DT_MODEL))
    return {
        "angle_mae_0.5s": float(err[:half, ANGLES].mean()),
        "angle_mae_2s": float(err[:, ANGLES].mean()),
        "pressure_mae_2s": float(err[:, PRESSURES].mean()),
        "velocity_mae_2s": float(err[:, 4:6].mean()),
        "angle_error_at_2s": float(err[-1, ANGLES].mean()),
    }


def evaluate_models(
    models: Mapping[str, Any],
    runs: list[Run] | Mapping[str, list[Run]],
    out: str | Path,
    *,
    truth: bool = True,
    n_steps: int = 100,
    example_s: float = 10.0,
) -> dict[str, Any]:
    """Compare ``models`` (name → one-step model) on ``runs`` (or on several named run sets, e.g. steps / sines
    / ramps); write ``summary.json``, ``horizon_<set>.png`` (per-state MAE against the horizon, 1 … n steps) and
    ``trajectory_<set>.png`` (one run rolled out open loop for ``example_s`` by every model, with the truth).

    Returns the summary: {set: {model: {"angle_mae_0.5s", "angle_mae_2s", "pressure_mae_2s", ...}}}.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sets = dict(runs) if isinstance(runs, Mapping) else {"eval": list(runs)}
    result: dict[str, Any] = {}
    curves: dict[str, dict[str, np.ndarray]] = {}
    for sname, sruns in sets.items():
        result[sname] = {}
        curves[sname] = {}
        for mname, model in models.items():
            err = horizon_errors(model, sruns, n_steps, truth=truth)
            curves[sname][mname] = err
            half = max(1, round(0.5 / DT_MODEL))
            result[sname][mname] = {
                "angle_mae_0.5s": float(err[:half, ANGLES].mean()),
                "angle_mae_2s": float(err[:, ANGLES].mean()),
                "pressure_mae_2s": float(err[:, PRESSURES].mean()),
                "velocity_mae_2s": float(err[:, 4:6].mean()),
            }
        _plot_horizon(curves[sname], out / f"horizon_{sname}.png", sname)
        _plot_trajectory(models, _view(sruns[0]), out / f"trajectory_{sname}.png", truth, example_s)
    (out / "summary.json").write_text(json.dumps(result, indent=2))
    return result


def _plot_horizon(curves: dict[str, np.ndarray], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 4, figsize=(14, 6), sharex=True)
    for j, ax in enumerate(axes.flat):
        for name, err in curves.items():
            steps = np.arange(1, len(err) + 1)
            ax.plot(steps, err[:, j], label=name)
        ax.set_title(f"{STATE_NAMES[j]} [{STATE_UNITS[j]}]")
        ax.set_xlabel("horizon (steps of 0.02 s)")
    axes.flat[0].set_ylabel("MAE")
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(f"open-loop error against horizon ({title})")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _plot_trajectory(models: Mapping[str, Any], run: Run, path: Path, truth: bool, seconds: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xs = _series(run, truth)
    n = min(len(run.t) - 1, max(1, math.floor(seconds / DT_MODEL)))
    u = torch.as_tensor(run.u[None, :n], dtype=torch.float32)
    x0 = torch.as_tensor(xs[None, 0], dtype=torch.float32)
    t = run.t[: n + 1] - run.t[0]
    fig, axes = plt.subplots(4, 2, figsize=(12, 10), sharex=True)
    for j, ax in enumerate(axes.T.flat):
        ax.plot(t, xs[: n + 1, j], "k", lw=2, label="truth" if truth else "measured")
        ax.set_ylabel(f"{STATE_NAMES[j]} [{STATE_UNITS[j]}]")
    for name, model in models.items():
        dev, dt = _model_device_dtype(model)
        pred = rollout_step(model, x0.to(dev, dt), u.to(dev, dt))[0].cpu().double().numpy()
        pred = np.concatenate([xs[:1], pred])
        for j, ax in enumerate(axes.T.flat):
            ax.plot(t, pred[:, j], lw=1, label=name)
    for j in range(4):
        axes[j, 0].plot(t, run.u[: n + 1, j], ":", color="grey", lw=1, label="command")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"open-loop rollout of {run.name} ({seconds:g} s from one state)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
