"""Job kinds: what a worker runs. Each calls the core functions of its area with the job's progress callback.

A kind's ``run(ctx)`` returns ``{"metrics": {...}, "fields": {...}}``: summary metrics merged into the record's
``metrics`` and record columns to set; metric series go through ``ctx.metric`` as the work proceeds. Artifacts
are written under ``ctx.artifact_dir``; whatever is there when a job fails or is cancelled stays (partial data).

``sleep`` is a diagnostic kind (harmless, no science): it sleeps in steps, reports progress, writes one metric
point per step and appends a line per step to ``partial.txt``; it can be told to fail at a step. The tests use it
to exercise supervision (cancel, kill, lease loss, restart) and the load test uses it to write metrics.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.db.base import json_safe
from app.jobs.worker import JobCancelled, JobContext
from core.progress import ProgressEvent, sub_callback

KindResult = dict[str, Any]


@dataclass(frozen=True)
class JobKind:
    name: str
    record_type: str | None
    run: Callable[[JobContext], KindResult]
    #: Stops by itself on cancel (``ctx.cancelled``) and saves what it has, instead of being interrupted.
    soft_cancel: bool = False


def run_sleep(ctx: JobContext) -> KindResult:
    p = ctx.params
    steps = int(p.get("steps", 10))
    seconds = float(p.get("seconds", 1.0))
    per_step = int(p.get("metrics_per_step", 1))
    fail_at = p.get("fail_at_step")
    partial = ctx.artifact_dir / "partial.txt"
    t0 = time.monotonic()
    for i in range(steps):
        time.sleep(seconds / steps)
        with partial.open("a") as f:
            f.write(f"step {i}\n")
        for k in range(per_step):
            ctx.metric("value", i * per_step + k, math.sin(0.1 * (i * per_step + k)))
        if fail_at is not None and i == int(fail_at):
            raise RuntimeError(f"diagnostic failure at step {i}")
        done = (i + 1) / steps
        elapsed = time.monotonic() - t0
        ctx.progress(ProgressEvent(done, f"step {i + 1}/{steps}", elapsed * (1 - done) / done, {"step": i}))
        ctx.log.info("sleep step %d/%d", i + 1, steps)
    return {"metrics": {"steps": steps, "seconds": seconds}}


def run_dataset(ctx: JobContext) -> KindResult:
    from core.data.format import save_dataset
    from core.data.generate import generate_dataset

    p = ctx.params
    if p["plant"] == "hardware":
        ds = _collect_from_robot(ctx)
    elif ctx.executor == "ray":
        from app.jobs.ray_executor import generate_dataset_job

        ds = generate_dataset_job(ctx)
    else:
        ds = generate_dataset(
            p["plant"],
            int(p["runs"]),
            float(p["duration_s"]),
            int(p["seed"]),
            signal=p.get("signal"),
            rig=p.get("rig"),
            progress=sub_callback(ctx.progress, 0.0, 0.9),
        )
    ctx.progress(ProgressEvent(0.9, "saving"))
    save_dataset(ds, ctx.artifact_dir)
    meta = json.loads((ctx.artifact_dir / "metadata.json").read_text())
    for i, run in enumerate(ds.runs):
        ctx.metric("run_duration_s", i, float(run.t[-1] - run.t[0]) if len(run.t) else 0.0)
    return {
        "metrics": {
            "runs": len(ds.runs),
            "samples": ds.n_samples,
            "dt": ds.dt,
            "total_duration_s": float(sum(r["duration_s"] for r in meta["runs"])),
        },
        "fields": {"content_hash": meta.get("hash")},
    }


def _collect_from_robot(ctx: JobContext) -> Any:
    """Hardware data collection (section 2.4): square-wave commands through the safety layer to the robot."""
    from core.hardware.collect import collect_dataset
    from core.hardware.plant import HardwareConfig, HardwarePlant

    p = ctx.params
    plant = HardwarePlant(HardwareConfig.model_validate(p["hardware"]))
    try:
        ds = collect_dataset(
            plant,
            int(p["runs"]),
            float(p["duration_s"]),
            int(p["seed"]),
            signal=p.get("signal"),
            progress=sub_callback(ctx.progress, 0.0, 0.9),
        )
    finally:
        plant.close()
    stop = ds.metadata.get("safety_stop")
    if stop is not None:
        ctx.log.warning("safety stop during collection: %s (the runs so far are kept)", stop)
    return ds


def _record_dir(ctx: JobContext, record_type: str, record_id: int) -> Path:
    from sqlalchemy import select

    from app.db.models import RECORD_CLASSES

    cls = RECORD_CLASSES[record_type]
    with ctx.db.read() as s:
        rec = s.scalars(select(cls).where(cls.id == record_id)).first()
        if rec is None or rec.status != "succeeded" or not rec.artifact_dir:
            raise ValueError(f"{record_type}_id: {record_type} {record_id} is not a succeeded {record_type}")
        path = (ctx.data_dir / rec.artifact_dir).resolve()
    return path


def _history_to_metrics(ctx: JobContext, history: list[dict[str, Any]]) -> None:
    for i, row in enumerate(history):
        step = float(row.get("epoch", i))
        for key, value in row.items():
            if key != "epoch" and isinstance(value, int | float) and math.isfinite(float(value)):
                ctx.metric(str(key)[:64], step, float(value))


def _json_safe(d: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = json_safe(d)
    return out


def run_model(ctx: JobContext) -> KindResult:
    from core.data.format import load_dataset
    from core.learning.bundle import load_bundle, save_bundle
    from core.learning.train import train_error, train_surrogate

    p = ctx.params
    dataset = load_dataset(_record_dir(ctx, "dataset", int(p["dataset_id"])))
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
        if p["kind"] == "hybrid":
            from core.physics.model import AnalyticalStepModel

            base: Any = AnalyticalStepModel()
        else:
            base = load_bundle(_record_dir(ctx, "model", int(p["base_model_id"])), device=ctx.device)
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
    from core.physics.model import AnalyticalStepModel

    models: dict[str, Any] = {"analytical": AnalyticalStepModel()}
    if p["kind"] == "error":
        models["N_sim (base)"] = base
    models[{"surrogate": "N_sim", "error": "N_sim + N_err", "hybrid": "analytical + N_err"}[p["kind"]]] = (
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


def run_experiment(ctx: JobContext) -> KindResult:
    from app.jobs.experiment import run_experiment_job

    return run_experiment_job(ctx)


def run_sweep(ctx: JobContext) -> KindResult:
    from app.jobs.sweep import run_sweep as run

    return run(ctx)


def run_experiment_batch(ctx: JobContext) -> KindResult:
    from app.jobs.batch import run_experiment_batch as run

    return run(ctx)


def run_pipeline(ctx: JobContext) -> KindResult:
    from core.experiments.reproduce import reproduce

    p = ctx.params
    if p.get("seeds") or p.get("instance_seeds"):
        return _run_pipeline_fanout(ctx)
    results = reproduce(
        p.get("preset", "smoke"),
        ctx.artifact_dir,
        int(p.get("seed", 0)),
        ctx.device,
        p.get("rig"),
        ctx.progress,
    )
    ctx.progress(ProgressEvent(1.0, "recording the pipeline's datasets, models and experiments"))
    link_pipeline_children(ctx, results)
    return {"metrics": pipeline_metrics(results)}


def _run_pipeline_fanout(ctx: JobContext) -> KindResult:
    """The pipeline over seeds × rig instances (core.experiments.fanout): one reproduce per combination in
    ``<artifacts>/seed-S_instance-I/``, ``aggregate.json`` / ``aggregate.md`` with means and 95 % CIs; on Ray
    when the service's executor is ``ray``, else one after another in this process. Every combination's
    datasets, models and experiments become child records (tagged with the combination's name)."""
    from core.experiments.fanout import fanout_reproduce

    p = ctx.params
    seeds = [int(s) for s in (p.get("seeds") or [p.get("seed", 0)])]
    instances = list(p.get("instance_seeds") or [None])

    def on_done(done: int, total: int) -> None:
        ctx.progress(ProgressEvent(0.95 * done / total, f"{done}/{total} combination(s) done"))

    from app.jobs.ray_executor import fanout_engine

    map_items, engine = fanout_engine(ctx.executor, ctx.ray_address, "experiment_batch", on_done)

    ctx.log.info("pipeline fan-out: seeds %s × instances %s, %s", seeds, instances, engine)
    result = fanout_reproduce(
        p.get("preset", "smoke"),
        ctx.artifact_dir,
        seeds,
        instances,
        map_items=map_items,
        engine=engine,
        progress=ctx.progress,
        device=ctx.device,
        rig=p.get("rig"),
    )
    ctx.progress(ProgressEvent(0.97, "recording every combination's datasets, models and experiments"))
    for row in result["combinations"]:
        sub = ctx.artifact_dir / str(row["dir"])
        results = json.loads((sub / "results.json").read_text())
        link_pipeline_children(ctx, results, out=sub, tag=str(row["dir"]))
    metrics: dict[str, Any] = {"combinations": result["n"], "wall_s": result["wall_s"]}
    for stat, agg in (result.get("improvement") or {}).items():
        if isinstance(agg, dict):
            metrics[f"improvement.{stat}"] = agg.get("mean")
            metrics[f"improvement.{stat}.ci95"] = agg.get("ci95")
    return {"metrics": _json_safe(metrics)}


def pipeline_metrics(results: dict[str, Any]) -> dict[str, Any]:
    """A pipeline record's summary metrics from reproduce's results (the API job and the CLI record the same)."""
    experiments = results.get("experiments") or {}
    metrics: dict[str, Any] = {}
    for name in ("rig_surrogate", "rig_combined"):
        for key in ("itae", "mean_error", "median_error"):
            value = (experiments.get(name) or {}).get(key)
            if isinstance(value, int | float):
                metrics[f"{name}.{key}"] = value
    metrics.update({f"improvement.{k}": v for k, v in (results.get("improvement") or {}).items()})
    metrics["total_s"] = (results.get("timing") or {}).get("total_s")
    return _json_safe(metrics)


#: Model directories of a reproduce output and their record kind.
PIPELINE_MODELS = {
    "surrogate": "surrogate",
    "combined": "error",
    "hybrid": "hybrid",
    "combined_history": "error",
}


def _experiment_model(name: str) -> str | None:
    if name.endswith("_history"):
        return "combined_history"
    for key in ("combined", "hybrid", "surrogate"):
        if key in name:
            return key
    return None


def link_pipeline_children(
    ctx: JobContext, results: dict[str, Any], *, out: Path | None = None, tag: str | None = None
) -> dict[str, list[int]]:
    """Child records (``pipeline_id``) for the datasets, models and experiments a reproduce run wrote into
    ``out`` (default: the job's artifact directory); ``tag`` is added to their tags (a fan-out's combination)."""
    import shutil

    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    from app.db.base import utcnow
    from app.db.models import Dataset, Experiment, Model
    from app.jobs import store
    from core.version import __version__, code_revision

    out = ctx.artifact_dir if out is None else out
    common = {
        "status": "succeeded",
        "origin": "api",
        "software_version": __version__,
        "code_revision": code_revision(),
        "pipeline_id": ctx.record_id,
        "job_id": ctx.job_id,
        "created_at": utcnow(),
        "finished_at": utcnow(),
        "seed": int(results.get("seed", ctx.params.get("seed", 0))),
        "tags": ["pipeline"] + ([tag] if tag else []),
    }
    children: dict[str, list[int]] = {"datasets": [], "models": [], "experiments": []}
    with ctx.db.write() as s:
        if not store.fenced(s, ctx.job_id, ctx.attempt, heartbeat_at=utcnow()):
            raise JobCancelled("this attempt no longer owns the job")
        for d in sorted((out / "datasets").glob("*/metadata.json")):
            meta = json.loads(d.read_text())
            plant = meta.get("plant", {})
            ds = Dataset(
                name=d.parent.name, params={"source": "pipeline", "name": d.parent.name},
                metrics={"runs": len(meta.get("runs", []))},
                plant=plant.get("kind", "") if isinstance(plant, dict) else str(plant),
                runs=len(meta.get("runs", [])), duration_s=meta.get("duration_s"), content_hash=meta.get("hash"),
                artifact_dir=ctx.relative(d.parent), **common,
            )  # fmt: skip
            s.add(ds)
            s.flush()
            children["datasets"].append(ds.id)
        model_ids: dict[str, int] = {}
        models_metrics = results.get("models") or {}
        for name, kind in PIPELINE_MODELS.items():
            path = out / "models" / name
            if not path.is_dir():
                continue
            mm = models_metrics.get(name) if isinstance(models_metrics, dict) else None
            m = Model(
                name=name, kind=kind, params={"source": "pipeline", "name": name},
                metrics=_json_safe(mm) if isinstance(mm, dict) else {},
                artifact_dir=ctx.relative(path), **common,
            )  # fmt: skip
            s.add(m)
            s.flush()
            model_ids[name] = m.id
            children["models"].append(m.id)
        for name, em in (results.get("experiments") or {}).items():
            key = _experiment_model(name)
            e = Experiment(
                name=name, plant="analytical" if name.startswith("sim_") else "rig",
                model_id=model_ids.get(key) if key else None, params={"source": "pipeline", "name": name},
                metrics=_json_safe(em) if isinstance(em, dict) else {}, **common,
            )  # fmt: skip
            s.add(e)
            s.flush()
            csv = out / "timeseries" / f"{name}.csv"
            if csv.is_file():
                edir = ctx.data_dir / "artifacts" / "experiments" / str(e.id)
                edir.mkdir(parents=True, exist_ok=True)
                pq.write_table(pacsv.read_csv(csv), edir / "timeseries.parquet", compression="zstd")
                shutil.copyfile(csv, edir / "timeseries.csv")
                e.artifact_dir = ctx.relative(edir)
            children["experiments"].append(e.id)
    return children


KINDS: dict[str, JobKind] = {
    "sleep": JobKind("sleep", None, run_sleep),
    "dataset": JobKind("dataset", "dataset", run_dataset),
    "model": JobKind("model", "model", run_model),
    "experiment": JobKind("experiment", "experiment", run_experiment, soft_cancel=True),
    "pipeline": JobKind("pipeline", "pipeline", run_pipeline),
    # Ray Tune (app/jobs/sweep.py) and batches fanned out on Ray (app/jobs/batch.py); see docs/ray.md
    "sweep": JobKind("sweep", None, run_sweep),
    "experiment_batch": JobKind("experiment_batch", None, run_experiment_batch),
}
