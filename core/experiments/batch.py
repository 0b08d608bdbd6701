"""Experiment batches: one closed-loop experiment per (seed, rig instance, controller setting), aggregated.

Engine-free like :mod:`core.data.fanout`: :func:`run_batch` maps :func:`run_item` over the items with any
``map_items`` (serial here; Ray tasks in ``app.jobs.ray_executor``) and :func:`aggregate` reduces the rows to one
table with the mean, standard deviation and a 95 % confidence interval (:mod:`core.experiments.stats`: a seeded
bootstrap for non-negative metrics, none when n < 3) of each metric per group. The paper reports one robot and
one run; a batch reports many.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from core.experiments import stats as _stats

#: t_{0.975, df} (re-exported; the intervals are :mod:`core.experiments.stats`'s).
t95 = _stats.t95


@dataclass(frozen=True)
class BatchItem:
    """One experiment: plant ``seed``, rig ``instance_seed`` (None: the default robot), NEMPC ``controller``
    overrides (a dict of NEMPCConfig fields) and its ``label`` for the table."""

    seed: int
    instance_seed: int | None = None
    controller: dict[str, Any] = field(default_factory=dict)
    label: str = "default"


def expand(
    seeds: Sequence[int],
    instance_seeds: Sequence[int | None] = (None,),
    controllers: dict[str, dict[str, Any]] | None = None,
) -> list[BatchItem]:
    """The full grid seeds × rig instances × controller settings (``{label: NEMPCConfig overrides}``)."""
    ctl = controllers or {"default": {}}
    return [
        BatchItem(int(s), i, dict(c), label)
        for s, i, (label, c) in itertools.product(seeds, instance_seeds, ctl.items())
    ]


def item_spec(item: BatchItem, base: dict[str, Any]) -> Any:
    """The :class:`~core.experiments.spec.ExperimentSpec` of one item: ``base`` (a spec as JSON) with the item's
    plant seed, rig instance (a rig plant only) and planner overrides."""
    from core.experiments.spec import ExperimentSpec

    data = dict(base)
    plant = dict(data.get("plant") or {"plant": "rig"})
    if plant.get("plant", "rig") == "rig" and item.instance_seed is not None:
        plant["instance_seed"] = item.instance_seed
    data["plant"] = plant
    planner = dict(data.get("planner") or {})
    if item.controller.get("planner", planner.get("planner", "nempc")) != planner.get("planner", "nempc"):
        planner = {}  # another planner kind: its own settings only
    data["planner"] = {**planner, **item.controller}
    data["seed"] = item.seed
    return ExperimentSpec.model_validate(data)


def run_item(
    item: BatchItem, *, base: dict[str, Any], device: str = "cpu", model_dir: str | None = None
) -> dict[str, Any]:
    """Run one experiment of the batch (:func:`core.experiments.run.run_experiment`); returns the item's fields
    and the experiment's scalar metrics (a table row). model_dir: the bundle a recorded model resolved to (the
    caller resolves record ids; a Ray task has no database)."""
    from core.experiments.run import run_experiment
    from core.plants.registry import PlantContext

    spec = item_spec(item, base)
    context = PlantContext(resolve_record=(lambda _id: Path(model_dir)) if model_dir else None)
    result = run_experiment(
        spec, device=device, context=context, name=f"batch-{item.label}-{item.seed}-{item.instance_seed}"
    )
    metrics = {
        k: float(v)
        for k, v in result.metrics.items()
        if isinstance(v, int | float) and not isinstance(v, bool)
    }
    return {**asdict(item), **metrics}


def aggregate(
    rows: Sequence[dict[str, Any]], by: Sequence[str], metrics: Sequence[str]
) -> list[dict[str, Any]]:
    """Group ``rows`` by the ``by`` fields; per metric: n, mean, std (ddof 1) and ci95 (:func:`summarize`).

    Non-finite values are left out of a metric's statistics (its n says how many counted). With n = 1 the std
    is NaN; with n < 3 the interval is NaN and ``ci_note`` says why.
    """
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r.get(k) for k in by), []).append(r)
    table = []
    for key, members in groups.items():
        out: dict[str, Any] = dict(zip(by, key, strict=True))
        out["runs"] = len(members)
        for m in metrics:
            out[m] = summarize(r.get(m) for r in members)
        table.append(out)
    return table


def summarize(values: Iterable[Any], *, nonnegative: bool | None = None, seed: int = 0) -> dict[str, Any]:
    """n, mean, std (ddof 1) and the 95 % interval of the finite numbers among ``values``
    (:func:`core.experiments.stats.summarize`: a seeded bootstrap for a non-negative statistic — by default when
    every value is ≥ 0, as errors and ITAE are —, Student t for a signed one, and no interval, ``ci_note`` saying
    so, when n < 3)."""
    return _stats.summarize(values, nonnegative=nonnegative, seed=seed)


MapItems = Callable[[Callable[[BatchItem], dict[str, Any]], list[BatchItem]], list[dict[str, Any]]]


def run_batch(
    items: list[BatchItem],
    run: Callable[[BatchItem], dict[str, Any]],
    *,
    map_items: MapItems | None = None,
    by: Sequence[str] = ("label", "instance_seed"),
    metrics: Sequence[str] = ("itae", "mean_error"),
) -> dict[str, Any]:
    """``{"rows": [...], "table": aggregate(rows, by, metrics)}`` with ``run`` mapped over ``items``."""
    rows = map_items(run, items) if map_items is not None else [run(i) for i in items]
    return {"rows": rows, "table": aggregate(rows, by, metrics)}
