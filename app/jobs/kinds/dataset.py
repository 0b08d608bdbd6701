"""The ``dataset`` job kind: open-loop runs on a plant spec (the one plant factory), or collected from a robot."""

from __future__ import annotations

import json
from typing import Any

from pydantic import TypeAdapter

from app.jobs.context import JobContext
from core.progress import ProgressEvent, sub_callback


def run_dataset(ctx: JobContext) -> dict[str, Any]:
    """``ctx.params``: ``plant`` (a plant spec as JSON), ``runs``, ``duration_s``, ``seed``, ``signal``."""
    from core.data.format import save_dataset
    from core.data.generate import generate_dataset
    from core.experiments.spec import PlantSpec

    p = ctx.params
    spec: Any = TypeAdapter(PlantSpec).validate_python(p["plant"])
    if callable(getattr(spec, "collect_runs", None)):  # a robot
        ds = spec.collect_runs(
            int(p["runs"]),
            float(p["duration_s"]),
            int(p["seed"]),
            signal=p.get("signal"),
            progress=sub_callback(ctx.progress, 0.0, 0.9),
            context=ctx.plant_context(),
        )
        stop = ds.metadata.get("safety_stop")
        if stop is not None:
            ctx.log.warning("safety stop during collection: %s (the runs so far are kept)", stop)
    elif ctx.executor == "ray":
        from app.jobs.ray_executor import generate_dataset_job

        ds = generate_dataset_job(ctx)
    else:
        ds = generate_dataset(
            spec,
            int(p["runs"]),
            float(p["duration_s"]),
            int(p["seed"]),
            signal=p.get("signal"),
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
