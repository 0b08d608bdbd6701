"""Training of N_sim (Algorithm 1) and N_err (Algorithm 2) by multi-step rollout.

Only the first true state of each window is shown; the model's own predictions are fed back for n steps and
the summed loss over the rollout is back-propagated. Loss at step i (σ = the std of the one-step change of
state in the training data, so every state weighs alike whatever its unit):

    l_i = ‖(x̂_i − x_i)/σ‖₁ + w_cos · (1 − cos(Δx̂_i/σ, Δx_i/σ)),   Δx̂_i = x̂_i − x̂_{i−1},  Δx_i = x_i − x_{i−1}

(the L1 term on the scaled state error, the cosine distance on the scaled change of state, so that predicted
changes pointing the wrong way are punished). Adam, gradient-norm clipping, a rollout curriculum of stages, early
stopping on the validation loss per stage with its best checkpoint kept.
"""

from __future__ import annotations

import copy
import math
import platform
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from core.data.format import Dataset, Run
from core.learning.config import ERROR_PRESETS, SURROGATE_PRESETS, TrainConfig, resolve_config
from core.learning.data import WindowSet, model_rate_views, split_runs, synthetic_windows
from core.learning.dlmpc import DlmpcModel
from core.learning.evaluate import summary
from core.learning.networks import (
    StepModel,
    build_net,
    last_layer,
    normalisation_of,
    rollout,
    set_normalisation,
)
from core.progress import ProgressCallback, ProgressTracker
from core.version import __version__, code_revision


@dataclass
class TrainResult:
    """model: the trained StepModel (eval mode); metrics: final figures; history: one dict per epoch;
    metadata: what :func:`core.learning.bundle.save_bundle` records (config, seed, dataset, split, versions);
    val_runs: the held-out runs (or blocks) the validation metrics were computed on, for evaluation figures."""

    model: StepModel
    metrics: dict[str, Any]
    history: list[dict[str, Any]]
    config: TrainConfig
    metadata: dict[str, Any] = field(default_factory=dict)
    val_runs: list[Run] = field(default_factory=list)


def rollout_loss(
    pred: torch.Tensor, x: torch.Tensor, scale: torch.Tensor, cosine_weight: float = 1.0
) -> torch.Tensor:
    """Summed rollout loss (see the module docstring), averaged over the batch.

    pred: (B, n, 8) predicted x̂_1..x̂_n; x: (B, n+1, 8) true x_0..x_n; scale: (8,) σ of the one-step change.
    """
    l1 = ((pred - x[:, 1:]) / scale).abs().sum(-1)
    prev = torch.cat([x[:, :1], pred[:, :-1]], 1)
    d_pred = (pred - prev) / scale
    d_true = (x[:, 1:] - x[:, :-1]) / scale
    cos = (d_pred * d_true).sum(-1) / (d_pred.norm(dim=-1) * d_true.norm(dim=-1)).clamp_min(1e-8)
    return (l1 + cosine_weight * (1.0 - cos)).sum(1).mean()


def normalisation_stats(ws: WindowSet) -> dict[str, np.ndarray]:
    """Standardisation of states and inputs and the std of the one-step change, from training series."""
    x = ws.x.double().numpy()
    u = ws.u.double().numpy()
    idx = ws.starts(1)
    dx = x[idx + 1] - x[idx]

    def std(a: np.ndarray) -> np.ndarray:
        s = a.std(0)
        return np.where(s > 1e-6, s, 1.0)

    return {
        "state_mean": x.mean(0),
        "state_std": std(x),
        "action_mean": u.mean(0),
        "action_std": std(u),
        "output_std": std(dx),
    }


def _runs_of(dataset: Dataset | list[Run], cfg: TrainConfig) -> tuple[list[Run], dict[str, Any]]:
    runs = list(dataset.runs if isinstance(dataset, Dataset) else dataset)
    meta = dataset.metadata if isinstance(dataset, Dataset) else {}
    if cfg.max_runs is not None:
        runs = runs[: cfg.max_runs]
    if cfg.max_seconds_per_run is not None:
        lim = cfg.max_seconds_per_run
        runs = [
            Run(r.t[m], r.u[m], r.x[m], None if r.x_true is None else r.x_true[m], r.name)
            for r in runs
            for m in [r.t - r.t[0] <= lim]
        ]
    if len(runs) == 0:
        raise ValueError("dataset: no runs")
    info = {
        "id": meta.get("id") or meta.get("name"),
        "hash": meta.get("hash"),
        "plant": meta.get("plant"),
        "runs": len(runs),
        "samples": sum(len(r.t) for r in runs),
        "dt": runs[0].dt,
    }
    return runs, info


def fit(
    model: StepModel,
    params: list[nn.Parameter],
    train_ws: WindowSet,
    val_ws: WindowSet,
    cfg: TrainConfig,
    rng: np.random.Generator,
    device: torch.device,
    progress: ProgressCallback | None,
    synthetic: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> tuple[list[dict[str, Any]], dict[str, float]]:
    """The training loop (see the module docstring); trains ``params`` of ``model`` in place and leaves the best
    checkpoint of the last stage in it. ``synthetic``: (x (P, h+n+1, 8), u (P, h+n, 4)) windows mixed into
    every batch at ``cfg.augment.fraction``, their first h = k − 1 states the past of a history-k model.
    Returns the per-epoch history and the training speed.

    A history-k model (``model.history`` > 1) gets each window's k − 1 recorded states before x_0 (from the
    same series: :meth:`WindowSet.starts` with ``history=k``); along the rollout its own predictions are
    shifted into the window (:func:`core.learning.networks.rollout`), as at inference."""
    opt = torch.optim.Adam(params, lr=cfg.lr)
    k = int(getattr(model, "history", 1))
    h = k - 1
    frac = cfg.augment.fraction if (synthetic is not None and cfg.augment is not None) else 0.0
    scale = model.loss_scale.detach()
    plan = []
    for st in cfg.stages:
        n_tr = len(train_ws.starts(st.horizon, cfg.window_stride, k))
        if n_tr == 0:
            raise ValueError(f"stages: no training window of {st.horizon + 1} samples")
        per_epoch = min(n_tr, cfg.windows_per_epoch or n_tr)
        plan.append(math.ceil(per_epoch / cfg.batch_size) * st.epochs)
    tracker = ProgressTracker(sum(plan), progress)
    history: list[dict[str, Any]] = []
    done = 0
    sample_steps = 0
    t_train = 0.0
    epoch_global = 0
    for si, st in enumerate(cfg.stages):
        n = st.horizon
        starts = train_ws.starts(n, cfg.window_stride, k)
        vstarts = val_ws.starts(n, max(1, n // 2), k)
        if len(vstarts) == 0:
            raise ValueError(f"stages: no validation window of {n + 1} samples")
        vsel = np.sort(rng.choice(vstarts, size=min(cfg.val_windows, len(vstarts)), replace=False))
        vx, vu = val_ws.batch(vsel, n)
        vx, vu = vx.to(device), vu.to(device)
        vpast = val_ws.past(vsel, k).to(device) if h else None
        best = math.inf
        best_state = copy.deepcopy(model.state_dict())
        bad = 0
        stage_end = done + plan[si]
        for ep in range(st.epochs):
            model.train()
            t0 = time.perf_counter()
            perm = rng.permutation(starts)[: cfg.windows_per_epoch or len(starts)]
            losses = []
            for b in range(0, len(perm), cfg.batch_size):
                sel = perm[b : b + cfg.batch_size]
                x, u = train_ws.batch(sel, n)
                past = train_ws.past(sel, k) if h else None
                if synthetic is not None and frac > 0:
                    m = max(1, round(x.shape[0] * frac / (1 - frac)))
                    j = torch.as_tensor(rng.integers(0, synthetic[0].shape[0], m))
                    x = torch.cat([x, synthetic[0][j, h : h + n + 1]])
                    u = torch.cat([u, synthetic[1][j, h : h + n]])
                    if past is not None:
                        past = torch.cat([past, synthetic[0][j, :h]])
                x, u = x.to(device), u.to(device)
                past = past.to(device) if past is not None else None
                loss = rollout_loss(rollout(model, x[:, 0], u, past), x, scale, cfg.cosine_weight)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.grad_clip is not None:
                    nn.utils.clip_grad_norm_(params, cfg.grad_clip)
                opt.step()
                losses.append(float(loss.detach()))
                sample_steps += x.shape[0] * n
                done += 1
                tracker.update(
                    done,
                    f"stage {si + 1}/{len(cfg.stages)} n={n} epoch {ep + 1}",
                    epoch=epoch_global + 1,
                    stage=si + 1,
                    horizon=n,
                    step=done,
                    loss=losses[-1] / n,
                )
            t_train += time.perf_counter() - t0
            model.eval()
            with torch.no_grad():
                val = float(rollout_loss(rollout(model, vx[:, 0], vu, vpast), vx, scale, cfg.cosine_weight))
            epoch_global += 1
            rec = {
                "epoch": epoch_global,
                "stage": si + 1,
                "horizon": n,
                "step": done,
                "loss": float(np.mean(losses)) / n,
                "val_loss": val / n,
                "lr": opt.param_groups[0]["lr"],
                "seconds": t_train,
            }
            history.append(rec)
            tracker.update(
                done,
                f"stage {si + 1} n={n} epoch {ep + 1} validated",
                **{
                    k: float(v)
                    for k, v in rec.items()
                    if k in ("epoch", "step", "loss", "val_loss", "horizon", "stage")
                },
            )
            if val < best - 1e-9:
                best, bad = val, 0
                best_state = copy.deepcopy(model.state_dict())
            else:
                bad += 1
            for g in opt.param_groups:
                g["lr"] *= cfg.lr_decay
            if bad >= cfg.patience:
                break
        model.load_state_dict(best_state)
        history[-1]["best_val_loss"] = best / n
        done = stage_end
        tracker.update(done, f"stage {si + 1} done", step=done, val_loss=best / n)
    model.eval()
    speed = {
        "train_seconds": t_train,
        "train_sample_steps": float(sample_steps),
        "train_sample_steps_per_s": sample_steps / max(t_train, 1e-9),
    }
    return history, speed


def _views(runs: list[Run], phases: int) -> list[Run]:
    return [v for r in runs for v in model_rate_views(r, phases)]


def _versions() -> dict[str, str]:
    return {
        "softmpc": __version__,
        "code_revision": code_revision(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def _finish(
    model: StepModel,
    base: Any | None,
    split_val: list[Run],
    cfg: TrainConfig,
) -> dict[str, Any]:
    val50 = [v for r in split_val for v in model_rate_views(r, 1)]
    truth = all(r.x_true is not None for r in val50)
    metrics: dict[str, Any] = {"val_truth": truth}
    if not cfg.final_eval:
        return metrics
    try:
        metrics.update({f"val_{k}": v for k, v in summary(model, val50, truth=truth).items()})
        if base is not None:
            metrics.update({f"base_val_{k}": v for k, v in summary(base, val50, truth=truth).items()})
    except ValueError as exc:  # validation runs shorter than 2 s
        metrics["val_note"] = str(exc)
    return metrics


def train_surrogate(
    dataset: Dataset | list[Run],
    *,
    preset: str | TrainConfig = "smoke",
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: ProgressCallback | None = None,
    overrides: dict[str, Any] | None = None,
    analytical: Any | None = None,
    state_history: int | None = None,
) -> TrainResult:
    """Train N_sim on simulated runs (any grid; taken at 50 Hz) — Algorithm 1.

    ``state_history`` = k sets the net's state-history input (the last k states; 1 = the paper; None: the preset's),
    as the override key ``history`` does.

    With ``augment`` in the config, ``analytical`` (a batched ``.step`` model; default: the
    ``AnalyticalStepModel`` of the dataset's recorded plant parameters) simulates the synthetic windows.

    Returns a surrogate :class:`StepModel` (CPU or ``device``), its metrics (validation angle MAE over 0.5 / 2 s
    against the validation runs' true states, training speed) and the per-epoch history.
    """
    cfg = resolve_config(preset, SURROGATE_PRESETS, _with_history_override(overrides, state_history))
    dev = torch.device(device)
    runs, ds_info = _runs_of(dataset, cfg)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    sp = split_runs(runs, cfg.val_fraction, mode=cfg.split, seed=seed)
    train_ws = WindowSet(_views(sp.train, cfg.phases), cfg.state_source)
    val_ws = WindowSet(_views(sp.val, 1), cfg.state_source)
    net = build_net(cfg.net)
    set_normalisation(net, normalisation_stats(train_ws))
    model = StepModel(sim=net, guards=cfg.guards).to(dev)
    t0 = time.perf_counter()
    synthetic = None
    aug_meta: dict[str, Any] | None = None
    if cfg.augment is not None:
        physics = analytical if analytical is not None else _analytical_for(dataset)
        h = model.history - 1  # a history-k surrogate's synthetic windows start k − 1 steps earlier
        synthetic = synthetic_windows(physics, cfg.augment, cfg.max_horizon + h, seed + 1)
        aug_meta = {"model_params": _analytical_params(physics), "seconds": time.perf_counter() - t0}
    history, speed = fit(model, list(net.parameters()), train_ws, val_ws, cfg, rng, dev, progress, synthetic)
    wall = time.perf_counter() - t0
    model = model.cpu().eval() if dev.type != "cpu" else model.eval()
    metrics = {**speed, "wall_seconds": wall, **_finish(model, None, sp.val, cfg)}
    metrics["n_params"] = sum(p.numel() for p in net.parameters())
    meta = {
        "kind": "surrogate",
        "seed": seed,
        "train_config": cfg.model_dump(mode="json"),
        "dataset": ds_info,
        "split": {
            "mode": cfg.split,
            "train": [r.name for r in sp.train],
            "val": [r.name for r in sp.val],
            "val_spans": sp.val_spans,
        },
        "normalisation": {"sim": normalisation_of(net)},
        "state_history": model.history,
        "augment": aug_meta,
        "versions": _versions(),
        "device": str(dev),
    }
    return TrainResult(model, metrics, history, cfg, meta, list(sp.val))


def train_error(
    dataset: Dataset | list[Run],
    base_model: Any,
    *,
    preset: str | TrainConfig = "smoke",
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: ProgressCallback | None = None,
    overrides: dict[str, Any] | None = None,
    state_history: int | None = None,
) -> TrainResult:
    """Train N_err on rig runs on top of a frozen base — Algorithm 2.

    ``state_history`` = k > 1 gives N_err the last k states (beyond the paper, its proposed remedy for hysteresis;
    1 = the paper; None: the preset's): the intended use is a k = 1 N_sim (it learns the hysteresis-free
    analytical model) and a history-k N_err that learns the rig's hysteresis from the recent past.

    ``base_model``: a surrogate :class:`StepModel` (→ the combined model N_sim + N_err; the surrogate is copied,
    frozen and kept in eval mode, gradients flow through it along the rollout) or any batched analytical model
    with ``.step(x, u)`` (→ the hybrid analytical + N_err, beyond the paper). Returns the combined model.
    """
    cfg = resolve_config(preset, ERROR_PRESETS, _with_history_override(overrides, state_history))
    if cfg.augment is not None:
        raise ValueError("augment: synthetic windows are for the surrogate only (the rig has no simulator)")
    dev = torch.device(device)
    runs, ds_info = _runs_of(dataset, cfg)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    sp = split_runs(runs, cfg.val_fraction, mode=cfg.split, seed=seed)
    train_ws = WindowSet(_views(sp.train, cfg.phases), cfg.state_source)
    val_ws = WindowSet(_views(sp.val, 1), cfg.state_source)
    err = build_net(cfg.net)
    set_normalisation(err, normalisation_stats(train_ws))
    if cfg.zero_init_output:
        with torch.no_grad():
            last_layer(err).weight.zero_()
            last_layer(err).bias.zero_()
    base_meta: dict[str, Any]
    if isinstance(base_model, DlmpcModel) and base_model.err is None:
        base_model = StepModel(sim=base_model.sim, guards=cfg.guards).eval()  # the paper's published N_sim
        base_model.bundle_info = {"kind": "surrogate", "source": "dlmpc"}
    if isinstance(base_model, StepModel | DlmpcModel) and base_model.err is not None:
        raise ValueError("base_model: already has an error network; give the surrogate alone")
    if isinstance(base_model, StepModel) and base_model.sim is not None:
        sim = copy.deepcopy(base_model.sim)
        model = StepModel(sim=sim, err=err, guards=cfg.guards, freeze_base=True)
        base_meta = dict(getattr(base_model, "bundle_info", {}) or {})
        base_meta.setdefault("kind", "surrogate")
        kind = "combined"
    else:
        analytical = base_model.analytical if isinstance(base_model, StepModel) else base_model
        model = StepModel(analytical=analytical, err=err, guards=cfg.guards, freeze_base=True)
        base_meta = {"kind": "analytical", "params": _analytical_params(analytical)}
        kind = "hybrid"
    model = model.to(dev)
    t0 = time.perf_counter()
    history, speed = fit(model, list(err.parameters()), train_ws, val_ws, cfg, rng, dev, progress)
    wall = time.perf_counter() - t0
    model = model.cpu().eval() if dev.type != "cpu" else model.eval()
    base_eval = (
        base_model.with_guards(cfg.guards.enabled) if isinstance(base_model, StepModel) else base_model
    )
    metrics = {**speed, "wall_seconds": wall, **_finish(model, base_eval, sp.val, cfg)}
    if "val_angle_mae_2s" in metrics and "base_val_angle_mae_2s" in metrics:
        metrics["val_angle_mae_2s_ratio"] = metrics["val_angle_mae_2s"] / max(
            metrics["base_val_angle_mae_2s"], 1e-12
        )
    metrics["n_params"] = sum(p.numel() for p in err.parameters())
    norm = {"err": normalisation_of(err)}
    if model.sim is not None:
        norm["sim"] = normalisation_of(model.sim)
    meta = {
        "kind": kind,
        "seed": seed,
        "train_config": cfg.model_dump(mode="json"),
        "dataset": ds_info,
        "split": {
            "mode": cfg.split,
            "train": [r.name for r in sp.train],
            "val": [r.name for r in sp.val],
            "val_spans": sp.val_spans,
        },
        "base": base_meta,
        "normalisation": norm,
        "state_history": model.history,
        "versions": _versions(),
        "device": str(dev),
    }
    return TrainResult(model, metrics, history, cfg, meta, list(sp.val))


def _with_history_override(overrides: dict[str, Any] | None, history: int | None) -> dict[str, Any] | None:
    if history is None:
        return overrides
    return {**(overrides or {}), "history": history}


def _analytical_params(analytical: Any) -> dict[str, Any] | None:
    params = getattr(analytical, "params", None)
    if params is None:
        return None
    dump = getattr(params, "model_dump", None)
    return dump(mode="json") if callable(dump) else None


def _analytical_for(dataset: Dataset | list[Run]) -> Any:
    """The analytical model of a dataset's recorded plant parameters (defaults where none are recorded)."""
    from core.physics.model import AnalyticalStepModel
    from core.physics.params import JointParams

    meta = dataset.metadata if isinstance(dataset, Dataset) else {}
    plant = meta.get("plant")
    if not isinstance(plant, dict):
        plant = {}
    params = plant.get("params") if plant.get("kind") == "analytical" else None
    return AnalyticalStepModel(JointParams(**(params or {})))
