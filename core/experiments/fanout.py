"""The reproduce pipeline fanned out over plant seeds × rig instances, aggregated with 95 % confidence intervals.

The paper reports one robot and one run. :func:`fanout_reproduce` runs :func:`core.experiments.reproduce.reproduce`
once per (seed, rig ``instance_seed``) combination, each into ``OUT/seed-S_instance-I/`` (``instance-default``:
the default robot), and aggregates the Table 2 statistics of every experiment (``rig_surrogate``,
``rig_combined``, …) and the improvement of the combined model over the surrogate, ``1 − combined/surrogate`` per
combination, into ``OUT/aggregate.json`` and ``OUT/aggregate.md``: n, mean, std (ddof 1) and the 95 % CI of the
mean (:mod:`core.experiments.stats`: a seeded bootstrap for the non-negative Table 2 statistics, Student t for the
signed improvement; no interval, and ``ci_note`` saying so, when n < 3).

Engine-free like :mod:`core.experiments.batch`: ``map_items`` maps :func:`run_combination` over the
combinations (serially by default; the CLI passes ``app.jobs.ray_executor.ray_map`` for Ray). Each combination
uses its own seed for every draw (data, training, controller, references), as a single reproduce with that seed.
"""

from __future__ import annotations

import functools
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from core.experiments.batch import aggregate
from core.experiments.stats import TOO_FEW, summarize
from core.progress import ProgressCallback, ProgressEvent, sub_callback
from core.version import code_revision

#: The Table 2 statistics aggregated per experiment (rad; ITAE in rad·s²).
STATS = ("mean_error", "median_error", "itae")
#: The improvement compares these two experiments: 1 − combined / surrogate.
BASELINE, COMPENSATED = "rig_surrogate", "rig_combined"


@dataclass(frozen=True)
class Combination:
    """One reproduce: plant ``seed`` (every draw) and rig ``instance_seed`` (None: the default robot)."""

    seed: int
    instance_seed: int | None = None

    @property
    def name(self) -> str:
        """Its output directory's name: ``seed-S_instance-I``."""
        inst = "default" if self.instance_seed is None else str(self.instance_seed)
        return f"seed-{self.seed}_instance-{inst}"


def combinations(seeds: Sequence[int], instances: Sequence[int | None] = (None,)) -> list[Combination]:
    """Every (seed, instance) pair, seeds outermost."""
    if not seeds:
        raise ValueError("seeds: give at least one seed")
    if not instances:
        raise ValueError("instances: give at least one rig instance")
    for name, vals in (("seeds", list(seeds)), ("instances", list(instances))):
        if len(set(vals)) != len(vals):
            raise ValueError(f"{name}: must not repeat a value")
    return [Combination(int(s), None if i is None else int(i)) for s in seeds for i in instances]


def run_combination(
    combo: Combination,
    *,
    preset: str,
    out: str | Path,
    device: str = "cpu",
    rig: dict[str, Any] | None = None,
    threads: int | None = 1,
    figures: bool = False,
    hybrid: bool | None = None,
    error_history: int | None = None,
    experiments: tuple[str, ...] | None = None,
    progress: ProgressCallback | None = None,
) -> dict[str, Any]:
    """Run one reproduce into ``out/combo.name``; returns its row: the combination, its directory and each
    experiment's :data:`STATS` (a plain dict, so that a Ray task can hand it back)."""
    from core.experiments.reproduce import reproduce

    rig_over = dict(rig or {})
    if combo.instance_seed is not None:
        if rig_over.get("plant", "rig") != "rig":
            raise ValueError(f"instances: a rig instance needs the rig, not plant {rig_over['plant']!r}")
        rig_over["instance_seed"] = combo.instance_seed
    result = reproduce(
        preset,  # type: ignore[arg-type]
        Path(out) / combo.name,
        combo.seed,
        device,
        rig_over or None,
        progress,
        threads=threads,
        figures=figures,
        hybrid=hybrid,
        error_history=error_history,
        experiments=experiments,
    )
    return {
        **asdict(combo),
        "dir": combo.name,
        "experiments": {
            name: {k: m.get(k) for k in STATS if isinstance(m.get(k), int | float)}
            for name, m in result["experiments"].items()
        },
        "total_s": float(result.get("timing", {}).get("total_s", math.nan)),
        "meaningless": bool(result.get("meaningless")),
    }


def improvement(row: dict[str, Any], stat: str) -> float:
    """1 − combined/surrogate of one combination's ``stat`` (NaN when either is missing or the baseline ≤ 0)."""
    ex = row["experiments"]
    try:
        base, comp = float(ex[BASELINE][stat]), float(ex[COMPENSATED][stat])
    except (KeyError, TypeError, ValueError):
        return math.nan
    return 1.0 - comp / base if base > 0 else math.nan


def aggregate_rows(rows: Sequence[dict[str, Any]], stats: Sequence[str] = STATS) -> dict[str, Any]:
    """``{"experiments": {name: {stat: {n, mean, std, ci95, ci_method, ci_note}}}, "improvement": {stat: {...}}}``
    over ``rows`` (one per combination, as :func:`run_combination` returns them): the experiments' statistics
    (non-negative: bootstrap) with :func:`core.experiments.batch.aggregate`, the improvement (signed: Student t)
    with :func:`core.experiments.stats.summarize`."""
    long: list[dict[str, Any]] = []
    for r in rows:
        for name, m in r["experiments"].items():
            long.append({"experiment": name, **{s: m.get(s) for s in stats}})
    table = {g["experiment"]: {s: g[s] for s in stats} for g in aggregate(long, ["experiment"], stats)}
    imp = {s: summarize((improvement(r, s) for r in rows), nonnegative=False) for s in stats} if rows else {}
    return {"experiments": table, "improvement": imp}


MapItems = Callable[[Callable[[Combination], dict[str, Any]], list[Combination]], list[dict[str, Any]]]


def fanout_reproduce(
    preset: str,
    out: str | Path,
    seeds: Sequence[int],
    instances: Sequence[int | None] = (None,),
    *,
    map_items: MapItems | None = None,
    engine: str = "local",
    progress: ProgressCallback | None = None,
    **options: Any,
) -> dict[str, Any]:
    """Reproduce for every (seed, instance) combination and aggregate (module docstring); returns the content of
    ``out/aggregate.json`` (also written, with ``aggregate.md``). ``options`` go to :func:`run_combination`
    (device, rig, threads, figures, hybrid, error_history, experiments). Without ``map_items`` the combinations run one after
    another here, with ``progress`` per combination."""
    combos = combinations(seeds, instances)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    run = functools.partial(run_combination, preset=preset, out=str(out), **options)
    if map_items is not None:
        rows = map_items(run, combos)
    else:
        rows = []
        for i, c in enumerate(combos):
            if progress is not None:
                progress(ProgressEvent(i / len(combos), f"{c.name} ({i + 1}/{len(combos)})"))
            sub = sub_callback(progress, i / len(combos), (i + 1) / len(combos))
            rows.append(run_combination(c, preset=preset, out=str(out), progress=sub, **options))
    result: dict[str, Any] = {
        "preset": preset,
        "seeds": [int(s) for s in seeds],
        "instances": list(instances),
        "engine": engine,
        "n": len(rows),
        "stats": list(STATS),
        **aggregate_rows(rows),
        "combinations": rows,
        "meaningless": any(r.get("meaningless") for r in rows),
        "wall_s": time.perf_counter() - t0,
        "code_revision": code_revision(),
    }
    (out / "aggregate.json").write_text(json.dumps(_finite(result), indent=2))
    (out / "aggregate.md").write_text(aggregate_markdown(result))
    if progress is not None:
        progress(ProgressEvent(1.0, f"{len(rows)} combination(s) done in {result['wall_s']:.0f} s"))
    return result


def _finite(v: Any) -> Any:
    """NaN / inf → None, so that aggregate.json is strict JSON."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _fmt(v: Any, d: int = 4) -> str:
    return f"{v:.{d}g}" if isinstance(v, int | float) and math.isfinite(v) else "—"


def aggregate_markdown(result: dict[str, Any]) -> str:
    """aggregate.md: one row per experiment and statistic (n, mean, std, 95 % CI), then the improvement."""
    lines = [
        f"# Reproduce over {result['n']} combination(s) (preset {result['preset']}, seeds {result['seeds']}, "
        f"rig instances {['default' if i is None else i for i in result['instances']]})",
        "",
    ]
    if result.get("meaningless"):
        lines += ["**Smoke preset: tiny data, models and runs — these numbers mean nothing.**", ""]
    lines += [
        "Mean over the combinations, standard deviation (ddof 1) and the 95 % confidence interval of the mean "
        "(errors and ITAE, never negative: a seeded bootstrap; the improvement: Student t; none when n < 3). "
        "Errors in rad, ITAE in rad·s².",
        "",
        "| experiment | statistic | n | mean | std | 95 % CI |",
        "|---|---|---|---|---|---|",
    ]
    for name, stats in result["experiments"].items():
        for s, v in stats.items():
            lines.append(
                f"| {name} | {s} | {v['n']} | {_fmt(v['mean'])} | {_fmt(v['std'])} | {_ci(v, _fmt)} |"
            )
    if result["improvement"]:
        lines += [
            "",
            f"Improvement of {COMPENSATED} over {BASELINE}, 1 − combined/surrogate per combination "
            "(paper, one run on hardware: ITAE 83 %, mean 52 %, median 88 %):",
            "",
            "| statistic | n | mean | std | 95 % CI |",
            "|---|---|---|---|---|",
        ]
        for s, v in result["improvement"].items():
            lines.append(f"| {s} | {v['n']} | {_pct(v['mean'])} | {_pct(v['std'])} | {_ci(v, _pct)} |")
    lines += ["", "| combination | directory | wall time (s) |", "|---|---|---|"]
    for r in result["combinations"]:
        inst = "default" if r["instance_seed"] is None else r["instance_seed"]
        lines.append(f"| seed {r['seed']}, instance {inst} | `{r['dir']}/` | {_fmt(r['total_s'], 3)} |")
    return "\n".join(lines) + "\n"


def _pct(v: Any) -> str:
    return f"{100 * v:.1f} %" if isinstance(v, int | float) and math.isfinite(v) else "—"


def _ci(v: dict[str, Any], fmt: Callable[[Any], str]) -> str:
    """A statistic's 95 % CI cell: ``[lo, hi]`` or the reason there is none."""
    lo, hi = v["ci95"]
    if not all(isinstance(x, int | float) and math.isfinite(x) for x in (lo, hi)):
        return str(v.get("ci_note") or TOO_FEW) if v.get("n", 0) < 3 else "—"
    return f"[{fmt(lo)}, {fmt(hi)}]"
