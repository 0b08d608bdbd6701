"""The ``sweep`` job kind: a hyper-parameter search of the surrogate on Ray Tune (Optuna search + ASHA).

Params: ``dataset_id`` (a succeeded dataset), ``trials`` (8), ``concurrency`` (2), ``seed`` (0), ``base`` (the
training preset the trials start from, "smoke"), ``population`` (NEMPC target population, 1500),
``max_generation_ms`` (10, the paper's 100 Hz control period), ``device``. The objective and the search space are
:mod:`core.experiments.sweep`'s.

The job's supervised process is the Tune driver (it joins ``SOFTMPC_RAY_ADDRESS`` or starts a local Ray); trials
run as Ray actors and hand their bundle back as a Tune checkpoint. When Tune is done the job process, and only it,
writes the records: every trial becomes a child :class:`~app.db.models.Model` (kind "surrogate", tags
``["sweep", "sweep-job-<id>", "trial"]``, params = its hyper-parameters, metrics = its objective, generation
time and validation errors, metric series = its per-epoch curves, artifact = its bundle); the best feasible trial
is tagged ``"best"`` and its id goes into the job's summary (``best_model_id``).
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from ray import tune
from sqlalchemy import insert

from app.db.base import json_safe, utcnow
from app.jobs.context import JobCancelled, JobContext
from core.experiments.sweep import EPOCHS_PER_TRIAL, SEARCH_SPACE
from core.progress import ProgressEvent


def tune_space() -> dict[str, Any]:
    """:data:`core.experiments.sweep.SEARCH_SPACE` as Ray Tune sampling domains."""
    out: dict[str, Any] = {}
    for name, (dist, *args) in SEARCH_SPACE.items():
        if dist == "choice":
            out[name] = tune.choice(list(args[0]))
        elif dist == "loguniform":
            out[name] = tune.loguniform(args[0], args[1])
        else:
            out[name] = tune.uniform(args[0], args[1])
    return out


def _trainable(config: dict[str, Any], *, dataset: Any, options: dict[str, Any]) -> None:
    """One Tune trial (runs in a Ray actor): per-epoch reports, then the final one with the bundle."""
    import torch

    from core.experiments.sweep import evaluate_trial
    from core.learning.bundle import save_bundle

    torch.set_num_threads(1)
    curves: list[dict[str, float]] = []

    def on_epoch(epoch: int, m: dict[str, float]) -> None:
        curves.append({"epoch": float(epoch), **m})
        tune.report(
            {"epoch": epoch, "val_loss": m["val_loss"], "val_loss_per_step": m["val_loss_per_step"],
             "objective": math.nan}
        )  # fmt: skip

    outcome = evaluate_trial(dataset, config, on_epoch=on_epoch, **options)
    with tempfile.TemporaryDirectory() as d:
        save_bundle(outcome.model, d, outcome.metadata)
        Path(d, "curves.json").write_text(
            json.dumps({"curves": curves, "history": json_safe(outcome.history)})
        )
        final = {**outcome.metrics, "epoch": EPOCHS_PER_TRIAL + 1}
        final["val_loss_per_step"] = curves[-1]["val_loss_per_step"] if curves else math.nan
        tune.report(final, checkpoint=tune.Checkpoint.from_directory(d))


def _dataset_dir(ctx: JobContext, dataset_id: int) -> Path:
    from app.db.models import Dataset as DatasetRecord

    with ctx.db.read() as s:
        rec = s.get(DatasetRecord, dataset_id)
        if rec is None or rec.status != "succeeded" or not rec.artifact_dir:
            raise ValueError(f"dataset_id: dataset {dataset_id} is not a succeeded dataset")
        return (ctx.data_dir / rec.artifact_dir).resolve()


#: The job context the Tune callback reports to (Tune pickles its run config: the callback holds no context).
_ACTIVE: dict[str, Any] = {}


class _Progress(tune.Callback):
    """Job progress from Tune's loop (done trials / all); a cancel raises JobCancelled here. Module level, so
    that Tune's pickled run config refers to it by name and never holds the job context."""

    def __init__(self) -> None:
        self.done = 0

    def on_step_begin(self, iteration: int, trials: list[Any], **info: Any) -> None:
        _ACTIVE["term"].check()  # a cancel (SIGTERM) is delivered here, outside Ray's C++ calls
        ctx = _ACTIVE["ctx"]
        n = int(ctx.params.get("trials", 8))
        ctx.progress(ProgressEvent(0.9 * self.done / n, f"{self.done}/{n} trial(s) done"))

    def on_trial_complete(self, iteration: int, trials: list[Any], trial: Any, **info: Any) -> None:
        self.done += 1
        _ACTIVE["ctx"].log.info("trial %s complete (%d done)", trial.trial_id, self.done)


def _progress_callback(ctx: JobContext) -> _Progress:
    _ACTIVE["ctx"] = ctx
    return _Progress()


def run_sweep(ctx: JobContext) -> dict[str, Any]:
    from ray.tune.schedulers import ASHAScheduler
    from ray.tune.search.optuna import OptunaSearch

    from app.jobs.ray_executor import RESOURCES, DeferredSigterm, connect
    from core.data.format import load_dataset

    p = ctx.params
    trials = int(p.get("trials", 8))
    seed = int(p.get("seed", 0))
    dataset = load_dataset(_dataset_dir(ctx, int(p["dataset_id"])))
    options = {
        "base": str(p.get("base", "smoke")),
        "seed": seed,
        "population": int(p.get("population", 1500)),
        "max_generation_ms": float(p.get("max_generation_ms", 10.0)),
        "device": ctx.device,
    }
    address = connect(ctx.ray_address)
    ctx.log.info("sweep of %d trial(s) on Ray at %s, options %s", trials, address, options)
    t0 = time.monotonic()

    res = RESOURCES["sweep"]
    trainable = tune.with_resources(
        tune.with_parameters(_trainable, dataset=dataset, options=options),
        {"cpu": float(res["num_cpus"]), "gpu": float(res["num_gpus"])},
    )
    storage = ctx.artifact_dir / "tune"
    tuner = tune.Tuner(
        trainable,
        param_space=tune_space(),
        tune_config=tune.TuneConfig(
            search_alg=OptunaSearch(metric="objective", mode="min", seed=seed),
            scheduler=ASHAScheduler(
                time_attr="epoch",
                metric="val_loss_per_step",
                mode="min",
                max_t=EPOCHS_PER_TRIAL + 1,
                grace_period=2,
                reduction_factor=2,
            ),
            num_samples=trials,
            max_concurrent_trials=int(p.get("concurrency", 2)),
            reuse_actors=True,  # a trial actor imports torch once, not once per trial
        ),
        run_config=tune.RunConfig(
            name="sweep",
            storage_path=str(storage),
            callbacks=[_progress_callback(ctx)],
            verbose=0,
            failure_config=tune.FailureConfig(max_failures=int(res["max_retries"])),
        ),
    )
    with DeferredSigterm() as term:
        _ACTIVE["term"] = term
        grid = tuner.fit()
        term.check()
    ctx.progress(ProgressEvent(0.9, "registering the trials"))
    return _register(ctx, grid, time.monotonic() - t0)


def _curves(result: Any) -> list[tuple[str, float, float]]:
    """(name, epoch, value) of a trial's per-epoch reports (Tune keeps them, also for pruned trials)."""
    df = result.metrics_dataframe
    out: list[tuple[str, float, float]] = []
    if df is None or "epoch" not in df:
        return out
    for _, row in df.iterrows():
        epoch = float(row["epoch"])
        if not 1 <= epoch <= EPOCHS_PER_TRIAL:
            continue
        for name in ("val_loss", "val_loss_per_step"):
            value = row.get(name)
            if isinstance(value, int | float) and math.isfinite(float(value)):
                out.append((name, epoch, float(value)))
    return out


def _register(ctx: JobContext, grid: Any, seconds: float) -> dict[str, Any]:
    from app.db.models import MetricPoint, Model
    from app.jobs import store
    from core.version import __version__, code_revision

    rows: list[dict[str, Any]] = []
    for r in grid:
        rows.append(
            {
                "trial_id": r.path.rsplit("/", 1)[-1] if r.path else "",
                "config": dict(r.config or {}),
                "metrics": dict(r.metrics or {}),
                "checkpoint": r.checkpoint,
                "error": repr(r.error) if r.error else None,
                "curves": _curves(r),
            }
        )
    finished = [r for r in rows if r["checkpoint"] is not None and r["error"] is None]
    feasible = [r for r in finished if r["metrics"].get("feasible")]
    best = min(feasible or finished, key=lambda r: float(r["metrics"]["objective"]), default=None)
    summary: dict[str, Any] = {"trials": len(rows), "finished": len(finished), "feasible": len(feasible)}
    models_dir = ctx.data_dir / "artifacts" / "models"
    with ctx.db.write() as s:
        if not store.fenced(s, ctx.job_id, ctx.attempt, heartbeat_at=utcnow()):
            raise JobCancelled("this attempt no longer owns the job")
        for i, row in enumerate(rows):
            m = row["metrics"]
            keep = {
                k: v for k, v in m.items() if isinstance(v, int | float | bool) and not k.startswith("time")
            }
            if row in finished:
                status, error = "succeeded", None
            elif row["error"]:
                status, error = "failed", row["error"]
            else:
                status, error = "cancelled", f"stopped early by the ASHA scheduler at epoch {m.get('epoch')}"
            tags = ["sweep", f"sweep-job-{ctx.job_id}", "trial"] + (["best"] if row is best else [])
            rec = Model(
                name=f"sweep {ctx.job_id} trial {i}", kind="surrogate", dataset_id=int(ctx.params["dataset_id"]),
                params={"source": "sweep", "sweep_job": ctx.job_id, "trial_id": row["trial_id"], **row["config"]},
                metrics=json_safe(keep), tags=tags, seed=int(ctx.params.get("seed", 0)), origin="api",
                status=status, error=error, job_id=ctx.job_id,
                software_version=__version__, code_revision=code_revision(), created_at=utcnow(),
                finished_at=utcnow(),
            )  # fmt: skip
            s.add(rec)
            s.flush()
            if row["checkpoint"] is not None:
                out = models_dir / str(rec.id)
                if out.exists():
                    shutil.rmtree(out)
                row["checkpoint"].to_directory(str(out))
                rec.artifact_dir = ctx.relative(out)
            points = [
                {"record_type": "model", "record_id": rec.id, "name": name, "step": step, "value": value}
                for name, step, value in row["curves"]
            ]
            if points:
                s.execute(insert(MetricPoint), points)
            row["model_id"] = rec.id
    if best is not None:
        summary.update(
            best_model_id=best["model_id"],
            best_objective=float(best["metrics"]["objective"]),
            best_generation_ms=float(best["metrics"].get("generation_ms", math.nan)),
            best_params=json_safe(best["config"]),
        )
    summary["sweep_s"] = round(seconds, 2)
    keys = ("objective", "val_rollout_error", "generation_ms", "feasible", "epoch")
    table = [
        {"model_id": r["model_id"], **r["config"], **{k: r["metrics"].get(k) for k in keys}} for r in rows
    ]
    (ctx.artifact_dir / "sweep.json").write_text(json.dumps(json_safe({**summary, "table": table}), indent=2))
    for r in rows:
        obj = r["metrics"].get("objective")
        if isinstance(obj, int | float) and math.isfinite(float(obj)):
            ctx.metric("trial_objective", float(r["model_id"]), float(obj))
    return {"metrics": json_safe(summary)}
