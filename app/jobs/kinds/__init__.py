"""Job kinds: what a worker runs, one module per kind, and :data:`KINDS`, the registry the worker reads.

A kind's ``run(ctx)`` returns ``{"metrics": {...}, "fields": {...}}``: summary metrics merged into the record's
``metrics`` and record columns to set; metric series go through ``ctx.metric`` as the work proceeds. Artifacts are
written under ``ctx.artifact_dir``. A kind's module is imported when a job of that kind runs (the sweep kind needs
Ray), so the registry names each ``run`` by module and function.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from app.jobs.context import JobContext


@dataclass(frozen=True)
class JobKind:
    """A job kind: its name, the record type it fills (None: a job without a record) and its ``run``."""

    name: str
    record_type: str | None
    target: str  # "module:function" under app.jobs.kinds
    #: Stops by itself on cancel (``ctx.cancelled``) and saves what it has, instead of being interrupted.
    soft_cancel: bool = False

    def run(self, ctx: JobContext) -> dict[str, Any]:
        module, _, func = self.target.partition(":")
        fn = getattr(importlib.import_module(f"app.jobs.kinds.{module}"), func)
        result: dict[str, Any] = fn(ctx)
        return result


KINDS: dict[str, JobKind] = {
    "sleep": JobKind("sleep", None, "sleep:run_sleep"),
    "dataset": JobKind("dataset", "dataset", "dataset:run_dataset"),
    "model": JobKind("model", "model", "model:run_model"),
    "experiment": JobKind("experiment", "experiment", "experiment:run_experiment_job", soft_cancel=True),
    "pipeline": JobKind("pipeline", "pipeline", "pipeline:run_pipeline"),
    # Ray Tune (sweep) and batches fanned out on Ray (batch); see docs/ray.md
    "sweep": JobKind("sweep", None, "sweep:run_sweep"),
    "experiment_batch": JobKind("experiment_batch", None, "batch:run_experiment_batch"),
}
