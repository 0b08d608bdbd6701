"""The ``model`` job kind: train a surrogate N_sim, an error model N_err on a recorded surrogate (the combined
model) or on the analytical model (the hybrid), then evaluate it on the held-out runs."""

from __future__ import annotations

import math
from typing import Any

from app.db.base import json_safe
from app.jobs.context import JobContext
from core.progress import ProgressEvent, sub_callback


def _history_to_metrics(ctx: JobContext, history: list[dict[str, Any]]) -> None:
    for i, row in enumerate(history):
        step = float(row.get("epoch", i))
        for key, value in row.items():
            if key != "epoch" and isinstance(value, int | float) and math.isfinite(float(value)):
                ctx.metric(str(key)[:64], step, float(value))


def _json_safe(d: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = json_safe(d)
    return out


def run_model(ctx: JobContext) -> dict[str, Any]:
    from core.data.format import load_dataset
    from core.learning.bundle import save_bundle
    from core.learning.loader import AnalyticalModelRef, RecordModelRef, load_model
    from core.learning.train import train_error, train_surrogate

    p = ctx.params
    dataset = load_dataset(ctx.record_dir("dataset", int(p["dataset_id"])))
    train_progress = sub_callback(ctx.progress, 0.0, 0.95)
    preset = p.get("preset", "smoke")
    overrides = p.get("overrides") or None
    if p["kind"] == "surrogate":
        result = train_surrogate(
            dataset,
            preset=preset,
            seed=int(p["seed"]),
            device=ctx.device,
            progress=train_progress,
            overrides=overrides,
        )
    else:
        ref: Any = (
            AnalyticalModelRef() if p["kind"] == "hybrid" else RecordModelRef(id=int(p["base_model_id"]))
        )
        base = load_model(ref, device=ctx.device, resolve_record=lambda i: ctx.record_dir("model", i))
        result = train_error(
            dataset,
            base,
            preset=preset,
            seed=int(p["seed"]),
            device=ctx.device,
            progress=train_progress,
            overrides=overrides,
        )
    _history_to_metrics(ctx, result.history)
    ctx.progress(ProgressEvent(0.95, "saving bundle"))
    save_bundle(result.model, ctx.artifact_dir, result.metadata)
    models: dict[str, Any] = {"analytical": load_model(AnalyticalModelRef())}
    if p["kind"] == "combined":
        models["N_sim (base)"] = base
    models[{"surrogate": "N_sim", "combined": "N_sim + N_err", "hybrid": "analytical + N_err"}[p["kind"]]] = (
        result.model
    )
    metrics = dict(result.metrics)
    metrics.update(_evaluation_figures(ctx, models, result.val_runs))
    return {"metrics": _json_safe(metrics)}


def _evaluation_figures(ctx: JobContext, models: dict[str, Any], val_runs: list[Any]) -> dict[str, float]:
    """Section 2.5 on the held-out runs: open-loop error against horizon and an example rollout of every model
    (``evaluation/*.png``, ``evaluation/summary.json``). Returns the summary's 2 s angle MAE per model."""
    from core.learning.evaluate import evaluate_models

    runs = [r.at_rate(0.02) for r in val_runs]
    n_steps = min([100, *(len(r.t) - 1 for r in runs)]) if runs else 0
    if n_steps < 5:
        ctx.log.info("no evaluation figures: the held-out runs are shorter than 5 model steps")
        return {}
    ctx.progress(ProgressEvent(0.97, "evaluation figures on the held-out runs"))
    truth = all(r.x_true is not None for r in runs)  # a robot's runs have no ground truth: score measured
    summary = evaluate_models(
        models,
        {"validation": runs},
        ctx.artifact_dir / "evaluation",
        truth=truth,
        n_steps=n_steps,
        example_s=4.0,
    )
    return {
        f"eval.{name}.angle_mae_{n_steps * 0.02:g}s": float(v["angle_mae_2s"])
        for name, v in summary["validation"].items()
    }
