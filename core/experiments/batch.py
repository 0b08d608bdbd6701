"""Experiment batches: one closed-loop experiment per (seed, rig instance, controller setting), aggregated.

Engine-free like :mod:`core.data.fanout`: :func:`run_batch` maps :func:`run_item` over the items with any
``map_items`` (serial here; Ray tasks in ``app.jobs.ray_executor``) and :func:`aggregate` reduces the rows to one
table with the mean, standard deviation and a 95 % confidence interval (Student t) of each metric per group. The
paper reports one robot and one run; a batch reports many.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

#: Two-sided 95 % Student t quantiles t_{0.975, df} for df = 1..30 (beyond: 1.96).
_T95 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
    2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)  # fmt: skip


def t95(df: int) -> float:
    """t_{0.975, df} (df ≥ 1)."""
    if df < 1:
        raise ValueError("df: must be >= 1")
    return _T95[df - 1] if df <= len(_T95) else 1.96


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


def run_item(
    item: BatchItem,
    *,
    plant: str = "rig",
    model_dir: str | None = None,
    reference: dict[str, Any] | None = None,
    duration_s: float | None = None,
    device: str = "cpu",
) -> dict[str, Any]:
    """Run one experiment; returns the item's fields and the experiment's scalar metrics (a table row)."""
    from core.control.config import NEMPCConfig
    from core.control.nempc import NEMPC
    from core.experiments.references import make_reference
    from core.experiments.runner import run_closed_loop
    from core.plants.factory import make_plant

    if model_dir is None:
        from core.physics.model import AnalyticalStepModel

        model: Any = AnalyticalStepModel()
    else:
        from core.learning.bundle import load_bundle

        model = load_bundle(model_dir, device=device)
    cfg = NEMPCConfig.model_validate(item.controller)
    spec: dict[str, Any] = {"plant": plant}
    if plant == "rig":
        spec.update(seed=item.seed, instance_seed=item.instance_seed)
    result = run_closed_loop(
        make_plant(spec),
        NEMPC(model, cfg, device),
        make_reference(reference or {"kind": "random_steps"}),
        duration_s=duration_s,
        control_dt=cfg.control_dt,
        seed=item.seed,
        name=f"batch-{item.label}-{item.seed}-{item.instance_seed}",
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
    """Group ``rows`` by the ``by`` fields; per metric: n, mean, std (ddof 1), ci95 = [mean ∓ t·std/√n].

    Non-finite values are left out of a metric's statistics (its n says how many counted). With n = 1 the std
    and the interval are NaN.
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


def summarize(values: Iterable[Any]) -> dict[str, Any]:
    """n, mean, std (ddof 1) and ci95 = [mean ∓ t·std/√n] of the finite numbers among ``values`` (others are
    left out; n counts the ones used). n = 1: std and interval NaN; n = 0: all NaN."""
    vals = [float(v) for v in values if isinstance(v, int | float) and math.isfinite(v)]
    n = len(vals)
    mean = sum(vals) / n if n else math.nan
    std = math.sqrt(sum((v - mean) ** 2 for v in vals) / (n - 1)) if n > 1 else math.nan
    half = t95(n - 1) * std / math.sqrt(n) if n > 1 else math.nan
    return {"n": n, "mean": mean, "std": std, "ci95": [mean - half, mean + half]}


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
