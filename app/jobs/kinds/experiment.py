"""The experiment job: NEMPC with a recorded model (or the analytical model) in closed loop on a plant.

Artifacts: ``timeseries.parquet`` and ``timeseries.csv`` (one row per control step, the columns of
:meth:`core.experiments.runner.ExperimentResult.columns`), ``result.json`` (metrics and metadata). The tracking
error over time goes into the metric series ``tracking_error`` (≤ 2000 points). A cancel stops the loop
gracefully (``run_closed_loop(stop=...)``): the steps done so far are saved, then the job is ``cancelled``.
Frames go to the live view through :func:`app.live.publisher.publisher_from_env` when the live view runs.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from app.jobs.worker import JobCancelled, JobContext

MAX_SERIES_POINTS = 2000


def _live_publisher(ctx: JobContext, label: str) -> Any | None:
    try:
        from app.live.publisher import publisher_from_env
    except ImportError:
        return None
    try:
        return publisher_from_env(ctx.record_id or ctx.job_id, job_id=ctx.job_id, label=label)
    except Exception:  # the live view is a nicety; the experiment runs without it
        ctx.log.warning("live view publisher unavailable", exc_info=True)
        return None


def plant_spec(params: dict[str, Any]) -> dict[str, Any]:
    """The ``core.plants.factory.make_plant`` spec of an experiment's parameters."""
    if params.get("plant") == "hardware":
        return {"plant": "hardware", **(params.get("hardware") or {})}
    spec: dict[str, Any] = {"plant": params.get("plant", "rig"), **(params.get("rig") or {})}
    if spec["plant"] == "rig":
        spec["seed"] = int(params.get("seed", 0))
    return spec


def _controller_model(ctx: JobContext, model_id: int | None) -> tuple[Any, str]:
    if model_id is None:
        from core.physics.model import AnalyticalStepModel

        return AnalyticalStepModel(), "analytical"
    from app.jobs.kinds import _record_dir
    from core.learning.bundle import load_bundle

    return load_bundle(_record_dir(ctx, "model", model_id), device=ctx.device), f"model {model_id}"


def run_experiment_job(ctx: JobContext) -> dict[str, Any]:
    from core.control.config import NEMPCConfig
    from core.control.nempc import NEMPC
    from core.experiments.references import make_reference
    from core.experiments.runner import run_closed_loop
    from core.plants.factory import make_plant

    p = ctx.params
    cfg = NEMPCConfig.model_validate(p.get("nempc") or {})
    reference = make_reference(p.get("reference") or {"kind": "random_steps"})
    model, model_label = _controller_model(ctx, p.get("model_id"))
    controller = NEMPC(model, cfg, ctx.device)
    plant = make_plant(plant_spec(p))
    publisher = _live_publisher(ctx, f"experiment {ctx.record_id}: NEMPC + {model_label} on {p.get('plant')}")
    try:
        result = run_closed_loop(
            plant,
            controller,
            reference,
            duration_s=p.get("duration_s"),
            control_dt=cfg.control_dt,
            # a robot runs in wall-clock time: the command takes effect after the actual compute time
            mode="realtime" if p.get("plant") == "hardware" else "simulated",
            on_frame=publisher,
            progress=ctx.progress,
            seed=int(p.get("seed", 0)),
            name=f"experiment-{ctx.record_id}",
            stop=ctx.cancelled,
        )
    finally:
        if publisher is not None:
            publisher.close("cancelled" if ctx.cancelled.is_set() else "finished")
        plant.close()
    _save(ctx, result)
    if ctx.cancelled.is_set():
        raise JobCancelled("cancelled; the steps done so far are saved")
    return {"metrics": {k: float(v) for k, v in result.metrics.items()}}


def _save(ctx: JobContext, result: Any) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = result.columns()
    pq.write_table(pa.table(cols), ctx.artifact_dir / "timeseries.parquet", compression="zstd")
    result.write_csv(ctx.artifact_dir / "timeseries.csv")
    from core.data.mcap import save_plan

    save_plan(result.plan, ctx.artifact_dir)  # the whole predicted path per step, for the MCAP export
    meta = {"metrics": result.metrics, "meta": result.meta}
    (ctx.artifact_dir / "result.json").write_text(json.dumps(meta, indent=2, default=str))
    if len(result.t):
        err = np.linalg.norm(result.ref - result.q, axis=1)
        idx = np.unique(np.linspace(0, len(err) - 1, min(len(err), MAX_SERIES_POINTS)).astype(int))
        for i in idx:
            ctx.metric("tracking_error", float(result.t[i]), float(err[i]))
