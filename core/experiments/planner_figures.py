"""Quality against compute per planner (issue 15): mean tracking error against rollouts per step and against step
time, at equal rollout budgets.

A *point* is one closed-loop experiment: one planner (``nempc``, ``mppi``, ``cem``, ``ps``) with one model on the
rig, its rollout budget set by :func:`core.control.planners.with_budget` from the preset's planner (same horizon,
knots, rates, cost and bounds: :func:`core.experiments.parts.comparable_planner`), on the preset's seeded step
reference. Its numbers: ``rollouts_per_step`` (sequences rolled out per control step, each over the horizon:
:func:`~core.control.planners.rollout_budget`), ``mean_error`` / ``median_error`` (rad), ``itae`` (rad·s²),
``step_time_ms_median`` (median wall time of one planner step, ms), ``wall_s`` (the experiment's wall time).

- :func:`points_from_experiments`: the points ``reproduce --planners`` already ran (Table 2 per planner, one budget);
- :func:`sweep`: the points at several budgets (e.g. 100, 400, 1500) for one model;
- :func:`write_planner_figure`: ``planner_compute.png`` (two panels, a line per planner and model) and
  ``planner_compute.json`` (the points and how they were made) side by side.

``python -m core.experiments.planner_figures --from OUT --budgets 100,400,1500`` runs :func:`sweep` on a finished
reproduce's models (``OUT/models``) and rig, and writes ``OUT/figures/planner_compute.png`` and
``OUT/planner_compute.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

#: Planner order and colours (the live view's sampled-path colours, in matplotlib's 0–1 RGB).
PLANNER_ORDER = ("nempc", "mppi", "cem", "ps")
PLANNER_COLORS = {
    "nempc": (170 / 255, 90 / 255, 200 / 255),
    "mppi": (150 / 255, 95 / 255, 40 / 255),
    "cem": (60 / 255, 60 / 255, 60 / 255),
    "ps": (215 / 255, 45 / 255, 45 / 255),
}
MODEL_LABELS = {"surrogate": "N_sim", "combined": "N_sim + N_err"}
#: reproduce's experiment per model (Table 2).
MODEL_EXPERIMENTS = {"surrogate": "rig_surrogate", "combined": "rig_combined"}
#: The numbers a point keeps from an experiment's metrics.
KEPT = ("mean_error", "median_error", "std_error", "itae", "step_time_ms_median")


def _point(
    planner: str, model: str, budget: int, rollouts: int, metrics: dict[str, Any], experiment: str
) -> dict[str, Any]:
    return {
        "planner": planner,
        "model": model,
        "budget": int(budget),
        "rollouts_per_step": int(rollouts),
        **{k: float(metrics[k]) for k in KEPT if k in metrics},
        "wall_s": float(metrics.get("wall_s", float("nan"))),
        "experiment": experiment,
    }


def planner_budget(kind: str, p: Any, seed: int, rollouts: int | None = None) -> Any:
    """Planner ``kind`` comparable with preset ``p``'s NEMPC, sized to ``rollouts`` (None: the preset's)."""
    from core.control.planners import with_budget
    from core.experiments.parts import comparable_planner

    cfg = comparable_planner(kind, p, seed)
    return cfg if rollouts is None else with_budget(cfg, rollouts)


def points_from_experiments(experiments: dict[str, Any], p: Any, seed: int) -> list[dict[str, Any]]:
    """The points of ``reproduce --planners``: its ``results.json["experiments"]`` (``rig_combined``,
    ``rig_combined@mppi``, ...) at the preset ``p``'s budget."""
    from core.control.planners import rollout_budget

    points = []
    for model, base in MODEL_EXPERIMENTS.items():
        for kind in PLANNER_ORDER:
            name = base if kind == "nempc" else f"{base}@{kind}"
            if name in experiments:
                rollouts = rollout_budget(planner_budget(kind, p, seed))
                points.append(_point(kind, model, p.population, rollouts, experiments[name], name))
    return points


def sweep(
    models: dict[str, Any],
    spec_rig: dict[str, Any],
    p: Any,
    seed: int,
    device: str,
    budgets: Sequence[int],
    planners: Sequence[str] = PLANNER_ORDER,
    *,
    n_steps: int | None = None,
    out: Path | None = None,
    progress: Any = None,
    context: Any = None,
) -> list[dict[str, Any]]:
    """Run every planner at every budget with every model of ``models`` (``{"combined": model, ...}``, keyed as
    :data:`MODEL_EXPERIMENTS`) on the rig ``spec_rig``, on preset ``p``'s seeded step reference (``n_steps``
    targets instead of the preset's, if given). ``out``: where ``timeseries/<name>.csv`` go. Returns the points,
    budget-major."""
    from core.control.planners import rollout_budget
    from core.experiments.parts import MODEL_DIRS, _experiment

    if not budgets or any(int(b) < 1 for b in budgets):
        raise ValueError("budgets: give rollout budgets ≥ 1")
    ref = p.references(seed)["steps"]
    if n_steps is not None:
        ref = ref.model_copy(update={"n": int(n_steps)})
    points = []
    for budget in budgets:
        for model, m in models.items():
            for kind in planners:
                cfg = planner_budget(kind, p, seed, int(budget))
                name = f"{MODEL_EXPERIMENTS[model]}@{kind}_b{budget}"
                t0 = time.perf_counter()
                if progress is not None:
                    progress(name)
                bundle = Path(out or ".") / "models" / MODEL_DIRS[model]
                res = _experiment(name, spec_rig, m, ref, p, seed, device, planner=cfg, context=context,
                                  model_ref={"kind": "bundle", "path": str(bundle)})  # fmt: skip
                if out is not None:
                    res.write_csv(Path(out) / "timeseries" / f"{name}.csv")
                metrics = {**res.metrics, "wall_s": time.perf_counter() - t0}
                points.append(_point(kind, model, int(budget), rollout_budget(cfg), metrics, name))
    return points


def machine() -> dict[str, Any]:
    """Where the points were measured: CPU, cores, load, torch threads."""
    import torch

    info: dict[str, Any] = {
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }
    with contextlib.suppress(OSError):
        info["load_avg_1_5_15"] = [round(x, 2) for x in os.getloadavg()]
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return info


def write_planner_figure(
    points: list[dict[str, Any]], out_dir: str | Path, *, json_dir: str | Path | None = None,
    meta: dict[str, Any] | None = None, png: bool = True,
) -> tuple[Path | None, Path]:  # fmt: skip
    """``out_dir/planner_compute.png`` (mean error against rollouts per step and against median step time, a line
    per planner and model) and ``json_dir/planner_compute.json`` (default: ``out_dir``): ``{"points", "meta",
    "best"}`` where ``best`` names, per model and budget (``"combined@400"``), the planner with the lowest mean
    error. The figure is None when no point has a finite error, or ``png`` is false (the JSON alone)."""
    import math

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path = Path(json_dir or out_dir) / "planner_compute.json"
    json_path.parent.mkdir(parents=True, exist_ok=True)
    best: dict[str, dict[str, Any]] = {}
    for pt in points:
        key = f"{pt['model']}@{pt['budget']}"
        if math.isfinite(pt.get("mean_error", math.nan)) and (
            key not in best or pt["mean_error"] < best[key]["mean_error"]
        ):
            best[key] = {"planner": pt["planner"], "mean_error": pt["mean_error"]}
    json_path.write_text(json.dumps({"points": points, "best": best, "meta": meta or {}}, indent=2))
    finite = [pt for pt in points if math.isfinite(pt.get("mean_error", math.nan))]
    if not finite or not png:
        return None, json_path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for model in MODEL_EXPERIMENTS:
        for kind in PLANNER_ORDER:
            pts = sorted(
                (pt for pt in finite if pt["planner"] == kind and pt["model"] == model),
                key=lambda pt: pt["rollouts_per_step"],
            )
            if not pts:
                continue
            style = {"color": PLANNER_COLORS[kind], "marker": "o", "lw": 1.5,
                     "ls": "-" if model == "combined" else "--",
                     "label": f"{kind} · {MODEL_LABELS[model]}"}  # fmt: skip
            err = [pt["mean_error"] for pt in pts]
            a1.plot([pt["rollouts_per_step"] for pt in pts], err, **style)
            a2.plot([pt.get("step_time_ms_median", math.nan) for pt in pts], err, **style)
    a1.set_xscale("log")
    a2.set_xscale("log")
    a1.set_xlabel("rollouts per step (sequences × horizon each)")
    a2.set_xlabel("median step time (ms)")
    a1.set_ylabel("mean tracking error (rad)")
    for ax in (a1, a2):
        ax.grid(True, which="both", alpha=0.3)
    a1.legend(fontsize=8, loc="lower left", bbox_to_anchor=(0.0, 1.01), ncol=4, frameon=False)
    fig.suptitle("Quality against compute per planner (same references, seed and model)", y=1.08)
    fig.tight_layout()
    png_path = out_dir / "planner_compute.png"
    fig.savefig(png_path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return png_path, json_path


def _int_list(name: str, text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise SystemExit(f"{name}: {text!r} is not a comma-separated list of integers") from None
    if not values or any(v < 1 for v in values):
        raise SystemExit(f"{name}: give integers ≥ 1")
    return values


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m core.experiments.planner_figures`` (module docstring). Bad input: exit 2 with one line."""
    ap = argparse.ArgumentParser(prog="python -m core.experiments.planner_figures", description=__doc__)
    ap.add_argument("--from", dest="src", required=True, type=Path, help="a finished reproduce's --out")
    ap.add_argument("--budgets", default="100,400,1500", help="rollouts per step, comma-separated")
    ap.add_argument("--planners", default=",".join(PLANNER_ORDER))
    ap.add_argument("--models", default="combined", help="surrogate and/or combined, comma-separated")
    ap.add_argument("--steps", type=int, default=None, help="step targets (default: the preset's)")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    ap.add_argument(
        "--out", type=Path, default=None, help="where the figure, JSON and time series go (default: --from)"
    )
    ap.add_argument("--preset", default=None, help="without results.json yet: the preset the models are of")
    ap.add_argument("--seed", type=int, default=0, help="with --preset: the seed of the references")
    ap.add_argument(
        "--rig", default=None, help='with --preset: RigConfig overrides JSON, e.g. {"instance_seed": 3}'
    )
    args = ap.parse_args(argv)

    def fail(msg: str) -> int:
        print(msg, file=sys.stderr)
        return 2

    results_path = args.src / "results.json"
    if not results_path.is_file() and args.preset is None:
        return fail(f"--from: {results_path} not found (run softmpc reproduce first, or give --preset)")
    try:
        budgets = _int_list("--budgets", args.budgets)
    except SystemExit as exc:
        return fail(str(exc))
    planners = [k.strip() for k in args.planners.split(",") if k.strip()]
    bad = [k for k in planners if k not in PLANNER_ORDER]
    if bad or not planners:
        return fail(f"--planners: {bad[0] if bad else '(none)'!r} is not one of {', '.join(PLANNER_ORDER)}")
    model_keys = [k.strip() for k in args.models.split(",") if k.strip()]
    if not model_keys or any(k not in MODEL_EXPERIMENTS for k in model_keys):
        return fail(f"--models: give {' and/or '.join(MODEL_EXPERIMENTS)}")
    if args.steps is not None and args.steps < 1:
        return fail("--steps: must be ≥ 1")

    import torch

    from core.experiments.parts import MODEL_DIRS
    from core.experiments.presets import get_preset
    from core.learning.loader import BundleModelRef, load_model

    torch.set_num_threads(max(1, args.threads))
    if args.preset is not None:  # the models of a reproduce still running (its results.json not written yet)
        from core.experiments.parts import rig_spec

        try:
            p = get_preset(args.preset)
            rig = rig_spec(json.loads(args.rig) if args.rig else None)
        except ValueError as exc:
            return fail(f"--preset/--rig: {str(exc).splitlines()[0]}")
        result: dict[str, Any] = {"preset": p.name, "seed": args.seed, "rig": rig, "experiments": {}}
    else:
        result = json.loads(results_path.read_text())
    p, seed = get_preset(result["preset"]), int(result["seed"])
    models = {
        k: load_model(BundleModelRef(path=str(args.src / "models" / MODEL_DIRS[k]))).eval()
        for k in model_keys
    }
    # the preset's budget on the preset's reference already ran in reproduce (Table 2 per planner): reuse it
    reused = []
    if args.steps is None and p.population in budgets:
        reused = [pt for pt in points_from_experiments(result["experiments"], p, seed)
                  if pt["model"] in model_keys and pt["planner"] in planners]  # fmt: skip
    have = {(pt["model"], pt["planner"]) for pt in reused}
    if len(have) == len(model_keys) * len(planners):
        budgets_run = [b for b in budgets if b != p.population]
    else:
        budgets_run, reused = budgets, []
    out_dir = args.out or args.src
    t0 = time.perf_counter()
    points = reused + (sweep(models, result["rig"], p, seed, "cpu", budgets_run, planners, n_steps=args.steps,
                             out=out_dir,
                             progress=lambda name: print(f"{time.perf_counter() - t0:7.0f} s  {name}", flush=True))
                       if budgets_run else [])  # fmt: skip
    meta = {
        "preset": p.name,
        "seed": seed,
        "rig": result["rig"],
        "budgets": budgets,
        "reused_from_reproduce": [pt["experiment"] for pt in reused],
        "n_steps": args.steps or p.n_steps,
        "hold_s": p.hold_s,
        "machine": machine(),
        "wall_s": time.perf_counter() - t0,
        "command": "python -m core.experiments.planner_figures "
        + " ".join(sys.argv[1:] if argv is None else argv),
    }
    png, js = write_planner_figure(points, out_dir / "figures", json_dir=out_dir, meta=meta)
    print(json.dumps({"figure": str(png), "json": str(js), "best": json.loads(js.read_text())["best"]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
