"""The ``pipeline`` job kind: the whole reproduce (core.experiments.reproduce), alone or fanned out over seeds
and rig instances, or with ``adapt`` the adaptation experiment (core.experiments.adapt: a drifting rig, the
combined model frozen, refit online and retrained offline; ``adapt.json`` / ``adapt.md``); the datasets, models
and experiments it wrote become child records of the pipeline."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from app.db.base import json_safe
from app.jobs.context import JobCancelled, JobContext
from app.jobs.kinds.stages import RECORDING, Stage, StageBoard, group_of, label_of, plan_stages
from core.progress import ProgressEvent


def _json_safe(d: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = json_safe(d)
    return out


def run_pipeline(ctx: JobContext) -> dict[str, Any]:
    """One reproduce in the job's artifact directory. Its stages are listed with their states and times as they
    happen (``stages.json``, :mod:`app.jobs.kinds.stages`); each dataset and model becomes a child record as
    soon as its stage has finished (a model with the training curves, metrics, dataset and training time a
    model trained from the form has), the experiments once the closed loop is done."""
    from core.experiments.reproduce import reproduce

    p = ctx.params
    if p.get("adapt") is not None:
        return _run_pipeline_adapt(ctx)
    if p.get("seeds") or p.get("instance_seeds"):
        return _run_pipeline_fanout(ctx)
    with _staged(ctx, plan_stages(p)) as (children, board):
        results = reproduce(
            p.get("preset", "smoke"),
            ctx.artifact_dir,
            int(p.get("seed", 0)),
            ctx.device,
            p.get("plant"),
            board,
            context=ctx.plant_context(),
            planners=tuple(p.get("planners") or ("nempc",)),
            mode=str(p.get("mode", "simulated")),
            planning=str(p.get("planning", "sync")),
            delay_compensation=bool(p.get("delay_compensation", False)),
            precision=p.get("precision"),
        )
        board(ProgressEvent(1.0, RECORDING))
        link_pipeline_children(ctx, results, children=children)
    return {"metrics": pipeline_metrics(results)}


#: The stages ``reproduce(adapt=...)`` announces before its runs (core/experiments/adapt.py) and their spans; the
#: runs' stages follow, in the order and spans of ``RUN_SPANS`` (parallel in simulated time, one after another in
#: real time).
ADAPT_STAGES = (
    ("datasets: analytical", 0.0, 0.05),
    ("training N_sim", 0.05, 0.2),
    ("datasets: the rig before the drift", 0.2, 0.25),
    ("training N_err before the drift", 0.25, 0.35),
    ("datasets: the drifted rig", 0.35, 0.4),
    ("training N_err on the drifted rig (offline)", 0.4, 0.55),
)


def plan_adapt_stages(params: dict[str, Any]) -> list[Stage]:
    """The stages of the adaptation experiment, planned ahead (the experiments' length from ``adapt.steps``)."""
    from core.experiments.adapt import DEFAULT_STEPS, RUN_SPANS

    steps = {**DEFAULT_STEPS, **((params.get("adapt") or {}).get("steps") or {})}
    length = float(steps["n"]) * float(steps["hold_s"])
    runs = RUN_SPANS[params.get("mode", "simulated") != "realtime"]
    out = []
    for key, lo, hi in (*ADAPT_STAGES, *((f"experiment {r}", a, b) for r, (a, b) in runs.items())):
        group = group_of(key)
        exp = group == "experiment"
        out.append(Stage(key, label_of(key), group, lo, hi, length if exp else hi - lo,
                         duration_s=length if exp else None))  # fmt: skip
    out.append(Stage(RECORDING, label_of(RECORDING), "other", 1.0, 1.0, 0.0))
    return out


@contextmanager
def _staged(ctx: JobContext, stages: list[Stage]) -> Iterator[tuple[PipelineChildren, StageBoard]]:
    """A reproduce's child records and stage board in the job's artifact directory; the board closed "done",
    "cancelled" or "failed" as the block ends."""
    _publish_artifact_dir(ctx)
    children = PipelineChildren(ctx, ctx.artifact_dir)
    board = StageBoard(children.observe(ctx.progress), ctx.artifact_dir, stages,
                       on_stage_end=children.stage_ended)  # fmt: skip
    children.board = board
    try:
        yield children, board
    except JobCancelled:
        board.close("cancelled")
        raise
    except BaseException:
        board.close("failed")
        raise
    board.close("done")


def _run_pipeline_adapt(ctx: JobContext) -> dict[str, Any]:
    """``reproduce(..., adapt=...)`` in the job's artifact directory (``adapt.json``, ``adapt.md``, the three runs'
    time series and events under ``timeseries/``), its stages streamed like a reproduce's; its datasets, the
    surrogate, the pre-drift and the drifted-rig combined models, every accepted refit candidate (its parent the
    model it replaced) and the three experiments become child records."""
    from core.experiments.reproduce import reproduce

    p = ctx.params
    kwargs = {k: v for k, v in (p.get("adapt") or {}).items() if v is not None}
    with _staged(ctx, plan_adapt_stages(p)) as (children, board):
        result = reproduce(p.get("preset", "smoke"), ctx.artifact_dir, int(p.get("seed", 0)), ctx.device,
                           p.get("plant"), board, context=ctx.plant_context(), adapt=kwargs,
                           mode=p.get("mode", "simulated"), planning=p.get("planning", "sync"),
                           delay_compensation=bool(p.get("delay_compensation", False)))  # fmt: skip
        board(ProgressEvent(1.0, RECORDING))
        exps = {f"adapt_{role}": m for role, m in (result.get("experiments") or {}).items()}
        children.record(datasets=True, models=True, results={"experiments": exps})
    return {"metrics": adapt_metrics(result)}


def adapt_metrics(result: dict[str, Any]) -> dict[str, Any]:
    """An adaptation pipeline's summary metrics from ``adapt.json``'s content."""
    metrics: dict[str, Any] = {f"after_drift.{k}": v for k, v in (result.get("after_drift") or {}).items()}
    for key in ("adaptive_vs_offline", "adaptive_vs_frozen_reduction", "worst_next_second_ratio",
                "worst_paired_ratio", "worst_paired_mean_ratio", "paired_over_margin", "paired_mean_over_margin",
                "worst_paired_mean_ratio_long", "paired_mean_over_margin_long", "candidates", "accepted"):  # fmt: skip
        metrics[key] = result.get(key)
    metrics["swaps"] = len(result.get("swaps") or [])
    metrics["total_s"] = (result.get("wall") or {}).get("total_s")
    return _json_safe(metrics)


def _publish_artifact_dir(ctx: JobContext) -> None:
    """The pipeline record's artifact directory from the start (not only at the end), so that its stages and
    files can be read while it runs."""
    from app.db.base import utcnow
    from app.db.models import Pipeline
    from app.jobs import store

    if ctx.record_type != "pipeline" or ctx.record_id is None:
        return
    with ctx.db.write() as s:
        if not store.fenced(s, ctx.job_id, ctx.attempt, heartbeat_at=utcnow()):
            raise JobCancelled("this attempt no longer owns the job")
        rec = s.get(Pipeline, ctx.record_id)
        if rec is not None and not rec.artifact_dir:
            rec.artifact_dir = ctx.relative(ctx.artifact_dir)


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
    "combined_drifted": "combined",  # the adaptation experiment's N_err retrained offline on the drifted rig
}
#: The adaptation experiment's runs (``adapt_<role>``) → the model each starts with.
ADAPT_EXPERIMENT_MODELS = {
    "adapt_frozen": "combined",
    "adapt_adaptive": "combined",
    "adapt_offline": "combined_drifted",
}


def _experiment_model(name: str) -> str | None:
    if name in ADAPT_EXPERIMENT_MODELS:
        return ADAPT_EXPERIMENT_MODELS[name]
    if name.endswith("_history"):
        return "combined_history"
    for key in ("combined", "hybrid", "surrogate"):
        if key in name:
            return key
    return None


#: The dataset each reproduce model is trained on (a directory of ``<out>/datasets``).
MODEL_DATASETS = {"surrogate": "analytical", "combined": "rig", "hybrid": "rig", "combined_history": "rig",
                  "combined_drifted": "rig_drifted"}  # fmt: skip
#: The model under each error model (None: the analytical model, or none).
MODEL_BASES = {"combined": "surrogate", "combined_history": "surrogate", "combined_drifted": "surrogate"}
#: The training stage of reproduce (its announcement, :mod:`app.jobs.kinds.stages`) → the model it trains.
TRAINING_STAGES = {
    "training N_sim": "surrogate",
    "training N_err (combined)": "combined",
    "training N_err on the analytical model (hybrid)": "hybrid",
    "training N_err before the drift": "combined",
    "training N_err on the drifted rig (offline)": "combined_drifted",
}
#: The training history keys a progress event after validation carries (core.learning.train.fit).
HISTORY_KEYS = ("epoch", "step", "loss", "val_loss", "horizon", "stage")


def _model_of_stage(key: str) -> str | None:
    if key.startswith("training N_err with the last"):
        return "combined_history"
    return TRAINING_STAGES.get(key)


def _parse_time(text: str | None) -> Any:
    from datetime import datetime

    if not text:
        return None
    try:
        return datetime.fromisoformat(text.removesuffix("Z"))
    except ValueError:
        return None


class PipelineChildren:
    """The child records (``pipeline_id``) of one reproduce output ``out``: datasets, models and experiments.

    ``observe(forward)`` wraps the progress callback to keep each training stage's per-epoch history (the
    events after validation); ``stage_ended`` (the :class:`StageBoard`'s hook) records a stage's datasets or
    model at once; :meth:`record_rest` what is left at the end. A model gets what a model trained from the form
    gets (app/jobs/kinds/model.py): metrics (the bundle's), the training curves as metric series, its dataset,
    its base model and its training time (started/finished at its stage's times). ``tag`` is added to every
    child's tags (a fan-out's combination)."""

    def __init__(self, ctx: JobContext, out: Path, tag: str | None = None, seed: int | None = None) -> None:
        self.ctx, self.out, self.tag = ctx, out, tag
        self.seed = int(ctx.params.get("seed", 0) if seed is None else seed)
        self.ids: dict[str, dict[str, int]] = {"datasets": {}, "models": {}, "experiments": {}}
        self.histories: dict[str, list[dict[str, float]]] = {}
        self.times: dict[str, tuple[Any, Any]] = {}
        self.board: StageBoard | None = None

    # ---------------------------------------------------------------------------------- progress

    def observe(self, forward: Any) -> Any:
        def cb(ev: ProgressEvent) -> None:
            cur = self.board.current if self.board is not None else None
            role = _model_of_stage(cur.key) if cur is not None else None
            m = ev.metrics
            if role is not None and "epoch" in m and "val_loss" in m and "loss" in m:
                row = {k: float(m[k]) for k in HISTORY_KEYS if k in m}
                rows = self.histories.setdefault(role, [])
                if not rows or rows[-1].get("epoch") != row["epoch"]:
                    rows.append(row)
            forward(ev)

        return cb

    def stage_ended(self, stage: Any) -> None:
        started, finished = _parse_time(stage.started_at), _parse_time(stage.finished_at)
        role = _model_of_stage(stage.key)
        try:
            if stage.group == "data":
                for name in ("analytical", "rig", "eval_analytical", "eval_rig"):
                    self.times.setdefault(f"dataset:{name}", (started, finished))
                self.record(datasets=True)
            elif role is not None:
                self.times[f"model:{role}"] = (started, finished)
                self.record(datasets=True, models=True)
        except JobCancelled:
            raise
        except Exception as exc:  # a busy database must not fail the pipeline: the end records what is left
            self.ctx.log.warning("recording after %r deferred to the end: %s", stage.key, exc)

    # ----------------------------------------------------------------------------------- records

    def _common(self, kind: str, name: str) -> dict[str, Any]:
        from app.db.base import utcnow
        from core.version import __version__, code_revision

        started, finished = self.times.get(f"{kind}:{name}", (None, None))
        return {
            "status": "succeeded",
            "origin": "api",
            "software_version": __version__,
            "code_revision": code_revision(),
            "pipeline_id": self.ctx.record_id,
            "job_id": self.ctx.job_id,
            "created_at": utcnow(),
            "started_at": started,
            "finished_at": finished or utcnow(),
            "seed": self.seed,
            "tags": ["pipeline"] + ([self.tag] if self.tag else []),
        }

    def record(
        self, *, datasets: bool = False, models: bool = False, results: dict[str, Any] | None = None
    ) -> None:
        """Records (in one fenced transaction) the datasets and models found in ``out`` that have none yet,
        and with ``results`` (reproduce's) the experiments."""
        from app.db.base import utcnow
        from app.jobs import store

        before = {k: dict(v) for k, v in self.ids.items()}
        try:
            with self.ctx.db.write() as s:
                if not store.fenced(s, self.ctx.job_id, self.ctx.attempt, heartbeat_at=utcnow()):
                    raise JobCancelled("this attempt no longer owns the job")
                if datasets:
                    self._datasets(s)
                if models:
                    self._models(s)
                if results is not None:
                    self._experiments(s, results)
        except BaseException:
            self.ids = before  # rolled back: those records do not exist
            raise

    def _datasets(self, s: Any) -> None:
        from app.db.models import Dataset

        for d in sorted((self.out / "datasets").glob("*/metadata.json")):
            name = d.parent.name
            if name in self.ids["datasets"]:
                continue
            meta = json.loads(d.read_text())
            plant = meta.get("plant", {})
            ds = Dataset(
                name=name, params={"source": "pipeline", "name": name},
                metrics={"runs": len(meta.get("runs", []))},
                plant=plant.get("kind", "") if isinstance(plant, dict) else str(plant),
                runs=len(meta.get("runs", [])), duration_s=meta.get("duration_s"), content_hash=meta.get("hash"),
                artifact_dir=self.ctx.relative(d.parent), **self._common("dataset", name),
            )  # fmt: skip
            s.add(ds)
            s.flush()
            self.ids["datasets"][name] = ds.id

    def _models(self, s: Any) -> None:
        from app.db.models import MetricPoint, Model

        for name, kind in PIPELINE_MODELS.items():
            path = self.out / "models" / name
            if name in self.ids["models"] or not (path / "metadata.json").is_file():
                continue
            meta = json.loads((path / "metadata.json").read_text())
            metrics = {k: v for k, v in (meta.get("metrics") or {}).items() if isinstance(v, int | float)}
            dataset_id = self.ids["datasets"].get(MODEL_DATASETS.get(name, ""))
            base = MODEL_BASES.get(name)
            base_id = self.ids["models"].get(base) if base else None
            params: dict[str, Any] = {
                "source": "pipeline", "name": name, "kind": kind, "preset": self.ctx.params.get("preset", "smoke"),
                "seed": self.seed, "dataset_id": dataset_id,
            }  # fmt: skip
            if base is not None:
                params["base_model_id"] = base_id
            stages = (meta.get("train_config") or {}).get("stages")
            if isinstance(stages, list):  # the rollout curriculum: the horizon and epochs of each stage
                params["curriculum"] = [
                    {"horizon": st.get("horizon"), "epochs": st.get("epochs")} for st in stages if isinstance(st, dict)
                ]  # fmt: skip
            m = Model(
                name=name, kind=kind, params=params, metrics=_json_safe(metrics), dataset_id=dataset_id,
                base_model_id=base_id, artifact_dir=self.ctx.relative(path), **self._common("model", name),
            )  # fmt: skip
            s.add(m)
            s.flush()
            self.ids["models"][name] = m.id
            points = [
                {"record_type": "model", "record_id": m.id, "name": key, "step": row["epoch"], "value": value}
                for row in self.histories.get(name, [])
                for key, value in row.items()
                if key != "epoch" and math.isfinite(value)
            ]
            if points:
                s.add_all([MetricPoint(**pt) for pt in points])
        self._refit_models(s)

    def _refit_models(self, s: Any) -> None:
        """The accepted refit candidates of an adaptation run (``models/refit_<n>``), in order: kind combined,
        ``params.parent_model_id`` the model each replaced, the gate's figures as metrics."""
        from app.db.models import Model
        from app.jobs.kinds.refit import GATE_METRICS

        dirs = sorted((self.out / "models").glob("refit_*/metadata.json"),
                      key=lambda d: int(d.parent.name.removeprefix("refit_") or 0))  # fmt: skip
        parent = self.ids["models"].get("combined")
        for d in dirs:
            name = d.parent.name
            if name in self.ids["models"]:
                parent = self.ids["models"][name]
                continue
            if parent is None:  # the model it replaced is not recorded yet
                return
            refit = json.loads(d.read_text()).get("refit") or {}
            dec = refit.get("decision") or {}
            metrics = {new: dec.get(old) for old, new in GATE_METRICS.items()}
            metrics.update({k: v for k, v in (refit.get("info") or {}).items()
                            if isinstance(v, int | float) and not isinstance(v, bool)})  # fmt: skip
            params = {"source": "refit", "name": name, "kind": "combined", "parent_model_id": parent,
                      "candidate": refit.get("number"), "t_request": refit.get("t_request"),
                      "t_answer": refit.get("t_answer"), "reason": dec.get("reason")}  # fmt: skip
            m = Model(
                name=name, kind="combined", params=_json_safe(params), metrics=_json_safe(metrics),
                dataset_id=self.ids["datasets"].get("rig"), base_model_id=self.ids["models"].get("surrogate"),
                artifact_dir=self.ctx.relative(d.parent), **self._common("model", name),
            )  # fmt: skip
            m.tags = [*m.tags, "refit"]
            s.add(m)
            s.flush()
            self.ids["models"][name] = parent = m.id

    def _experiments(self, s: Any, results: dict[str, Any]) -> None:
        import shutil

        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        from app.db.models import Experiment

        for name, em in (results.get("experiments") or {}).items():
            if name in self.ids["experiments"]:
                continue
            key = _experiment_model(name)
            e = Experiment(
                name=name, plant="analytical" if name.startswith("sim_") else "rig",
                model_id=self.ids["models"].get(key) if key else None, params={"source": "pipeline", "name": name},
                metrics=_json_safe(em) if isinstance(em, dict) else {}, **self._common("experiment", name),
            )  # fmt: skip
            s.add(e)
            s.flush()
            csv = self.out / "timeseries" / f"{name}.csv"
            if csv.is_file():
                edir = self.ctx.data_dir / "artifacts" / "experiments" / str(e.id)
                edir.mkdir(parents=True, exist_ok=True)
                pq.write_table(pacsv.read_csv(csv), edir / "timeseries.parquet", compression="zstd")
                shutil.copyfile(csv, edir / "timeseries.csv")
                if csv.with_suffix(".plan.npy").is_file():  # the whole predicted path, for the MCAP export
                    shutil.copyfile(csv.with_suffix(".plan.npy"), edir / "plan.npy")
                e.artifact_dir = self.ctx.relative(edir)
            self.ids["experiments"][name] = e.id

    def listed(self) -> dict[str, list[int]]:
        return {k: sorted(v.values()) for k, v in self.ids.items()}


def link_pipeline_children(
    ctx: JobContext,
    results: dict[str, Any],
    *,
    out: Path | None = None,
    tag: str | None = None,
    children: PipelineChildren | None = None,
) -> dict[str, list[int]]:
    """Child records (``pipeline_id``) for the datasets, models and experiments a reproduce run wrote into
    ``out`` (default: the job's artifact directory) that have none yet; ``tag`` is added to their tags (a
    fan-out's combination); ``children``: the recorder that recorded some of them already."""
    if children is None:
        out = ctx.artifact_dir if out is None else out
        children = PipelineChildren(ctx, out, tag, int(results.get("seed", ctx.params.get("seed", 0))))
    children.record(datasets=True, models=True, results=results)
    return children.listed()
