"""The experiment job: one :class:`~core.experiments.spec.ExperimentSpec` through
:func:`core.experiments.run.run_experiment` (the planner with its model in closed loop on the plant).

Artifacts: ``timeseries.parquet`` and ``timeseries.csv`` (one row per control step, the columns of
:meth:`core.experiments.runner.ExperimentResult.columns`), ``result.json`` (metrics and metadata). The tracking
error over time goes into the metric series ``tracking_error`` (≤ 2000 points). A cancel stops the loop
gracefully (``run_experiment(should_stop=...)``): the steps done so far are saved, then the job is ``cancelled``.
Frames go to the live view through :func:`app.live.publisher.publisher_from_env` when the live view runs.

``ctx.params`` may carry ``adapt`` (a :class:`~core.learning.refit.RefitConfig`, beside the spec's fields): the
online refit of N_err while the run lasts (:mod:`app.jobs.kinds.refit`: refits in a worker process, the gate,
hot swaps between two steps, a model record per accepted candidate); its summary is ``metrics["adaptation"]``.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from app.jobs.context import JobCancelled, JobContext
from app.jobs.control import ControlServer
from core.experiments.control import RunControl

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


def _record_name(ctx: JobContext) -> str:
    """The experiment record's user name ('' when it has none, or there is no record)."""
    if ctx.record_id is None:
        return ""
    from app.db.models import Experiment

    try:
        with ctx.db.read() as s:
            rec = s.get(Experiment, ctx.record_id)
            return str(rec.name or "") if rec is not None else ""
    except Exception:  # a name is a nicety; the experiment runs without it
        ctx.log.warning("could not read the experiment's name", exc_info=True)
        return ""


def run_experiment_job(ctx: JobContext) -> dict[str, Any]:
    """``ctx.params`` is the validated :class:`~core.experiments.spec.ExperimentSpec` (as JSON), with ``adapt``
    (a RefitConfig) or without."""
    from core.experiments.run import run_experiment
    from core.experiments.spec import ExperimentSpec
    from core.learning.refit import RefitConfig

    params = dict(ctx.params)
    adapt = params.pop("adapt", None)
    spec = ExperimentSpec.model_validate(params)
    control = RunControl()
    adaptation = None
    if adapt is not None:
        from app.jobs.kinds.refit import ExperimentAdaptation

        adaptation = ExperimentAdaptation(ctx, spec, RefitConfig.model_validate(adapt), control)
    name = _record_name(ctx)
    # the record's one display name (the dashboard's): its user name, else its kind, id and what it is
    display = name or f"experiment {ctx.record_id} · {spec.label()}"
    publisher = _live_publisher(ctx, name or spec.label())  # the view shows the id beside it
    server = ControlServer(
        control, ctx.artifact_dir, load_model=lambda mid: _load_record_model(ctx, mid)
    ).start()
    try:
        result = run_experiment(
            spec,
            on_frame=publisher,
            progress=ctx.progress,
            should_stop=ctx.cancelled,
            device=ctx.device,
            context=ctx.plant_context(),
            name=display,
            control=control,
            model=adaptation.model if adaptation is not None else None,
        )
    finally:
        server.close()
        if adaptation is not None:
            adaptation.close()
        if publisher is not None:
            publisher.close("cancelled" if ctx.cancelled.is_set() else "finished")
    metrics: dict[str, Any] = {k: float(v) for k, v in result.metrics.items()}
    if adaptation is not None:
        metrics["adaptation"] = result.meta["adaptation"] = adaptation.summary(result.meta.get("events", []))
    _save(ctx, result)
    if ctx.cancelled.is_set():
        raise JobCancelled("cancelled; the steps done so far are saved")
    return {"metrics": metrics}


def _load_record_model(ctx: JobContext, model_id: int) -> tuple[Any, str]:
    """A finished model record, loaded for a hot swap (on the control channel's thread, off the loop)."""
    from core.learning.loader import RecordModelRef, load_model

    pc = ctx.plant_context()
    model = load_model(RecordModelRef(id=model_id), device=ctx.device, resolve_record=pc.resolve_record)
    return model, f"model {model_id}"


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
