"""Online refit of N_err in an experiment the service runs (issue 17): ``POST /experiments`` with ``adapt``.

The experiment job (:mod:`app.jobs.kinds.experiment`) builds an :class:`ExperimentAdaptation` around the run's
:class:`~core.experiments.control.RunControl` before the loop starts:

- the planner's model (a model record of kind ``combined``) is loaded once and handed to the run;
- its training dataset record is split again as its training split it (the bundle's ``train_config`` and
  ``seed``): the training part is the refit's replay, the validation part the gate's original set, and the first
  model's open-loop 2 s error on it fixes the gate's bound (:func:`core.learning.refit.first_original_error`);
- a :class:`~core.learning.refit.RefitWorker` (a spawned process: no refit ever runs in the control process) and
  a :class:`~core.learning.refit.OnlineAdapter` fed by the runner's rows (``RunControl.add_row_sink``): core
  records every gate decision (a ``refit`` event) and hot-swaps every accepted candidate between two steps (a
  ``model`` event), both in ``meta["events"]`` of the experiment's ``result.json``;
- every **accepted** candidate becomes a model record, off the control loop, on a recorder thread of the job:
  its bundle under ``<data>/artifacts/models/<id>/`` and the record (kind ``combined``; ``params.parent_model_id``
  the model it replaced, ``params.experiment_id`` the run that made it; ``base_model_id`` and ``dataset_id`` its
  first ancestor's: the N_sim under it and the original data it replayed; ``metrics`` the gate's figures and the
  refit's own) in one transaction fenced by the job's attempt, as the pipeline job records its children;
- a model an operator swaps in while the run adapts (``POST /experiments/{id}/control`` with ``model_id``) is
  followed (core's ``followed`` event): the next candidate is refit from it and its record's
  ``params.parent_model_id`` is that model's id; a refit already under way from the model it replaced is
  answered but not swapped in (decision ``superseded``).

:meth:`ExperimentAdaptation.summary` is the experiment record's ``metrics["adaptation"]``: the number of
candidates and of accepted ones, each decision, each swap (row, run time s, candidate, model version, model id).
"""

from __future__ import annotations

import json
import queue
import shutil
import threading
from typing import Any

from app.db.base import json_safe
from app.jobs.context import JobCancelled, JobContext
from core.learning.refit import RefitConfig
from core.progress import ProgressEvent

#: The gate's figures (GateDecision fields) → their names in a refit model's metrics (as in the refit event).
GATE_METRICS = {
    "candidate_recent": "recent_error",
    "current_recent": "current_recent_error",
    "candidate_original": "original_error",
    "current_original": "current_original_error",
    "original_bound": "original_bound",
    "margin": "margin",
}


def _views(runs: list[Any]) -> list[Any]:
    from core.state import DT_MODEL

    return [r.at_rate(DT_MODEL) if r.dt < DT_MODEL * 0.99 else r for r in runs]


def buffer_control_dt(spec: Any) -> float:
    """The control period (s) the run will step at: the planner's, or the learned plant's 0.02 s multiple that
    :func:`core.experiments.run.run_experiment` takes when the plant steps slower."""
    import math

    from core.state import DT_MODEL

    dt = float(spec.planner.control_dt)
    if spec.plant.plant == "learned" and dt + 1e-12 < DT_MODEL:
        dt = math.ceil(DT_MODEL / dt - 1e-9) * dt
    return dt


class ExperimentAdaptation:
    """The online refit of one experiment job (module docstring). ``start`` before the run, ``close`` after."""

    def __init__(self, ctx: JobContext, spec: Any, cfg: RefitConfig, control: Any) -> None:
        from app.db.models import Model
        from core.data.format import load_dataset
        from core.experiments.references import make_reference
        from core.learning.config import TrainConfig
        from core.learning.data import split_runs
        from core.learning.loader import RecordModelRef, load_model
        from core.learning.refit import OnlineAdapter, RefitWorker, first_original_error

        if not isinstance(spec.model, RecordModelRef):
            raise ValueError("adapt: online refit needs a model record of kind combined")
        self.ctx, self.cfg, self.control = ctx, cfg, control
        self.model_id = int(spec.model.id)
        with ctx.db.read() as s:
            rec = s.get(Model, self.model_id)
            if rec is None or rec.kind != "combined" or rec.dataset_id is None:
                raise ValueError(f"adapt: model {self.model_id} is not a combined model with its dataset")
            self.dataset_id, self.base_model_id = int(rec.dataset_id), rec.base_model_id
            self.root_name = rec.name or f"model {self.model_id}"
        bundle = ctx.record_dir("model", self.model_id)
        meta = json.loads((bundle / "metadata.json").read_text())
        tc = TrainConfig.model_validate(meta["train_config"]) if meta.get("train_config") else None
        self.model = load_model(
            spec.model, device=ctx.device, resolve_record=ctx.plant_context().resolve_record
        )
        runs = list(load_dataset(ctx.record_dir("dataset", self.dataset_id)).runs)
        if tc is not None and tc.max_runs is not None:
            runs = runs[: tc.max_runs]
        sp = split_runs(runs, tc.val_fraction if tc else 0.2, mode=tc.split if tc else "runs",
                        seed=int(meta.get("seed", 0)))  # fmt: skip
        orig_train, orig_val = _views(sp.train), _views(sp.val)
        ctx.progress(
            ProgressEvent(0.0, "online refit: the first model's error on its original validation runs")
        )
        self.first_original = first_original_error(self.model, orig_val, cfg.gate_horizon_s)
        self.worker = RefitWorker(
            orig_train, orig_val, cfg, base_config=tc, first_original=self.first_original
        )
        self.adapter = OnlineAdapter(control, self.model, self.worker, cfg, buffer_control_dt(spec),
                                     on_answer=self._on_answer, on_follow=self._on_follow,
                                     reference=make_reference(spec.reference))  # fmt: skip
        control.add_row_sink(self.adapter.on_row)
        #: Candidate number → the model record made of it (accepted candidates only).
        self.recorded: dict[int, int] = {}
        self.unrecorded: dict[int, str] = {}
        #: the record ids of the models in use, oldest first (the last: the parent of the next candidate)
        self._parents = [self.model_id]
        self._queue: queue.Queue[tuple[dict[str, Any], Any] | None] = queue.Queue()
        self._thread = threading.Thread(target=self._recorder, name="refit-recorder", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------------ on the loop's thread (O(1))
    def _on_answer(self, entry: dict[str, Any], candidate: Any) -> None:
        if entry["decision"]["accepted"] or entry.get("rollback"):
            self._queue.put((entry, candidate))

    def _on_follow(self, entry: dict[str, Any]) -> None:
        self._queue.put(({"followed": True, **entry}, None))

    # ------------------------------------------------------------------------------ the recorder thread
    def _recorder(self) -> None:
        while (item := self._queue.get()) is not None:
            entry, candidate = item
            if entry.get("followed"):  # an operator's swap: that model is the parent of the next candidate
                rid = entry.get("record_id")
                self._parents.append(int(rid) if rid is not None else self._parents[-1])
                continue
            if entry.get("rollback") and len(self._parents) > 1:
                self._parents.pop()  # the model on probation was swapped out: the one before it is the parent
            if not entry["decision"]["accepted"]:
                continue
            try:
                self.recorded[entry["number"]] = self._record(entry, candidate)
            except (
                Exception
            ) as exc:  # a busy database must not stop the run: the summary says what is missing
                self.ctx.log.warning("refit candidate %s not recorded: %s", entry["number"], exc)
                self.unrecorded[entry["number"]] = f"{type(exc).__name__}: {exc}"[:300]
                self._parents.append(self._parents[-1])  # its place in the chain: the last recorded ancestor

    def _record(self, entry: dict[str, Any], candidate: Any) -> int:
        from app.db.base import utcnow
        from app.db.models import Model
        from app.jobs import store
        from core.learning.bundle import save_bundle
        from core.version import __version__, code_revision

        ctx, n = self.ctx, int(entry["number"])
        dec, info = entry["decision"], entry.get("info") or {}
        metrics = {new: dec.get(old) for old, new in GATE_METRICS.items()}
        metrics.update(
            {k: v for k, v in info.items() if isinstance(v, int | float) and not isinstance(v, bool)}
        )
        params = {"source": "refit", "parent_model_id": self._parents[-1], "experiment_id": ctx.record_id,
                  "candidate": n, "t_request": entry["t_request"], "t_answer": entry["t_answer"],
                  "reason": dec.get("reason"), "refit": self.cfg.model_dump(mode="json")}  # fmt: skip
        out = None
        try:
            with ctx.db.write() as s:
                if not store.fenced(s, ctx.job_id, ctx.attempt, heartbeat_at=utcnow()):
                    raise JobCancelled("this attempt no longer owns the job")
                now = utcnow()
                m = Model(
                    name=f"{self.root_name} · refit {n} (experiment {ctx.record_id})"[:200], kind="combined",
                    status="succeeded", origin="api", params=json_safe(params), metrics=json_safe(metrics),
                    tags=["refit"], notes="", seed=self.cfg.seed + n, software_version=__version__,
                    code_revision=code_revision(), job_id=ctx.job_id, dataset_id=self.dataset_id,
                    base_model_id=self.base_model_id, created_at=now, started_at=now, finished_at=now,
                )  # fmt: skip
                s.add(m)
                s.flush()
                out = ctx.data_dir / "artifacts" / "models" / str(m.id)
                save_bundle(candidate, out, {"refit": json_safe(entry), "parent_model_id": self._parents[-1],
                                             "experiment_id": ctx.record_id})  # fmt: skip
                m.artifact_dir = ctx.relative(out)
                model_id = int(m.id)
        except BaseException:
            if out is not None:  # rolled back: no record points at it
                shutil.rmtree(out, ignore_errors=True)
            raise
        self._parents.append(model_id)
        return model_id

    # ------------------------------------------------------------------------------------------ the end
    def close(self) -> None:
        """Stop the schedule and the worker process, then record what is still queued."""
        try:
            self.adapter.close()
            self.worker.close()
        finally:
            self._queue.put(None)
            self._thread.join(timeout=120)

    def summary(self, events: list[dict[str, Any]]) -> dict[str, Any]:
        """``metrics["adaptation"]`` of the experiment record (module docstring); ``events``: the run's."""
        hist = self.adapter.history
        decisions = [
            {"candidate": h["number"], "t_request": h["t_request"], "t_answer": h["t_answer"],
             "accepted": h["decision"]["accepted"], "reason": h["decision"]["reason"],
             **{new: h["decision"].get(old) for old, new in GATE_METRICS.items()}}
            for h in hist
        ]  # fmt: skip
        swaps = [
            {"step": e.get("step"), "t": e.get("t"), "candidate": e.get("candidate"),
             "model_version": e.get("model_version"), "model_id": self.recorded.get(int(e.get("candidate") or 0))}
            for e in events
            if e.get("kind") == "model" and e.get("source") == "refit"
        ]  # fmt: skip
        out: dict[str, Any] = {
            "model_id": self.model_id,
            "first_original_error": self.first_original,
            "candidates": len(hist),
            "accepted": sum(1 for h in hist if h["decision"]["accepted"]),
            "decisions": decisions,
            "swaps": swaps,
            "model_ids": [self.recorded[k] for k in sorted(self.recorded)],
            "followed": [_followed(f) for f in self.adapter.followed],
            "waited_s": self.adapter.waited_s,
        }
        if self.unrecorded:
            out["unrecorded"] = {str(k): v for k, v in self.unrecorded.items()}
        return json_safe(out)  # type: ignore[no-any-return]


def _followed(entry: dict[str, Any]) -> dict[str, Any]:
    """A swap by someone else the adapter took up, as ``metrics["adaptation"]["followed"]`` lists it."""
    keys = ("t", "model_version", "source")
    return {**{k: entry.get(k) for k in keys}, "model_id": entry.get("record_id")}
