"""The ``experiment_batch`` job kind: closed-loop experiments over seeds × rig instances × controller settings.

Params: ``seeds`` (list), ``instance_seeds`` (list; null = the default robot), ``controllers``
(``{label: planner overrides}``) and ``experiment``: the :class:`~core.experiments.spec.ExperimentSpec` every
item starts from (its plant, model, planner, reference and duration). With ``executor=ray`` every experiment is a Ray task (``RESOURCES
["experiment_batch"]``), else they run one after another in the job's process. The job process writes
``batch.json`` (``rows``: one per experiment; ``table``: per (label, instance) group n, mean, std and 95 % CI of
``itae`` and ``mean_error``, :func:`core.experiments.batch.aggregate`) and the series ``itae`` (one point per
experiment).
"""

from __future__ import annotations

import functools
import json
from typing import Any

from app.db.base import json_safe
from app.jobs.context import JobContext
from core.progress import ProgressEvent


def run_experiment_batch(ctx: JobContext) -> dict[str, Any]:
    from core.experiments.batch import expand, run_batch, run_item

    p = ctx.params
    items = expand(
        [int(s) for s in p.get("seeds", [0])],
        list(p.get("instance_seeds") or [None]),
        p.get("controllers") or None,
    )
    base = dict(p["experiment"])
    model = base.get("model") or {}
    model_dir = str(ctx.record_dir("model", int(model["id"]))) if model.get("kind") == "record" else None
    run = functools.partial(run_item, base=base, device=ctx.device, model_dir=model_dir)

    def on_done(done: int, total: int) -> None:
        ctx.progress(ProgressEvent(0.95 * done / total, f"{done}/{total} experiment(s) done"))

    from app.jobs.ray_executor import fanout_engine

    map_items, engine = fanout_engine(ctx.executor, ctx.ray_address, "experiment_batch", on_done)
    if map_items is not None:
        ctx.log.info("experiment batch of %d on %s", len(items), engine)
    else:

        def map_items(fn: Any, xs: list[Any]) -> list[Any]:
            out = []
            for i, x in enumerate(xs):
                out.append(fn(x))
                on_done(i + 1, len(xs))
            return out

    result = run_batch(items, run, map_items=map_items)
    (ctx.artifact_dir / "batch.json").write_text(json.dumps(json_safe(result), indent=2))
    for i, row in enumerate(result["rows"]):
        if isinstance(row.get("itae"), int | float):
            ctx.metric("itae", i, float(row["itae"]))
    return {"metrics": {"experiments": len(result["rows"]), "groups": len(result["table"])}}
