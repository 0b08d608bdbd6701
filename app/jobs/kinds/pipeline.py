"""The ``pipeline`` job kind: the whole reproduce (core.experiments.reproduce), alone or fanned out over seeds
and rig instances; the datasets, models and experiments it wrote become child records of the pipeline."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from app.db.base import json_safe
from app.jobs.context import JobCancelled, JobContext
from core.progress import ProgressEvent


def _json_safe(d: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = json_safe(d)
    return out


def run_pipeline(ctx: JobContext) -> dict[str, Any]:
    from core.experiments.reproduce import reproduce

    p = ctx.params
    if p.get("seeds") or p.get("instance_seeds"):
        return _run_pipeline_fanout(ctx)
    results = reproduce(
        p.get("preset", "smoke"),
        ctx.artifact_dir,
        int(p.get("seed", 0)),
        ctx.device,
        p.get("plant"),
        ctx.progress,
        context=ctx.plant_context(),
        planners=tuple(p.get("planners") or ("nempc",)),
        mode=str(p.get("mode", "simulated")),
        planning=str(p.get("planning", "sync")),
    )
    ctx.progress(ProgressEvent(1.0, "recording the pipeline's datasets, models and experiments"))
    link_pipeline_children(ctx, results)
    return {"metrics": pipeline_metrics(results)}


def _run_pipeline_fanout(ctx: JobContext) -> dict[str, Any]:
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
        rig=p.get("plant"),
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
    "combined": "combined",
    "hybrid": "hybrid",
    "combined_history": "combined",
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
                if csv.with_suffix(".plan.npy").is_file():  # the whole predicted path, for the MCAP export
                    shutil.copyfile(csv.with_suffix(".plan.npy"), edir / "plan.npy")
                e.artifact_dir = ctx.relative(edir)
            children["experiments"].append(e.id)
    return children
