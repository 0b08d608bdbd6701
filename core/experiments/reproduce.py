"""``softmpc reproduce``: the whole method from data to the paper's Table 2 in one call.

``reproduce()`` runs the stages in order, each a function a reader can follow (progress fractions in brackets):
1. datasets [0–0.15]: analytical runs (for N_sim) and rig runs (for N_err), plus held-out evaluation runs;
2. N_sim [0.15–0.40] on the analytical runs; N_err [0.40–0.55] on the rig runs on top of N_sim (the combined
   model, Eq. 9); analytical + N_err [0.55–0.62] (the hybrid, beyond the paper); with ``error_history`` k > 1,
   also N_err with the last k states as input (beyond the paper, its proposed remedy for hysteresis);
3. open-loop model checks (2 s angle MAE against the analytical model and the rig); ``variants``: the paper's
   combined model against each beyond-the-paper variant (guards off, hybrid, state history) on the held-out
   rig runs (angle and pressure MAE over the horizon);
4. closed loop [0.62–1.0], one NEMPC setting for every model:
   ``sim_surrogate`` (analytical plant, N_sim: Figure 8); ``rig_surrogate`` / ``rig_combined`` (the same step
   reference: Table 2, Figures 11–12); ``rig_combined_sine`` / ``rig_combined_ramp`` (Figure 13) and their
   ``_preview`` twins (reference previewed along the horizon, beyond the paper); ``rig_hybrid`` and
   ``rig_history`` (the hybrid and the state-history N_err, when trained; ``improvement_variants`` compares
   each with ``rig_combined``);
5. ``results.json``, ``timeseries/<experiment>.csv``, ``table2.md``, ``figures/*.png``, bundles and datasets.

Stage functions: :func:`stage_data` (1), :func:`stage_train` (2), :func:`stage_checks` (3),
:func:`run_experiments` (4: every experiment an :class:`~core.experiments.spec.ExperimentSpec` through
:func:`~core.experiments.run.run_experiment`), :func:`stage_report` (5). The sizes, training configs, planner and
references come from one :class:`~core.experiments.presets.Preset`.

``rig`` is the plant standing for the rig in data and experiments: RigConfig overrides (``{"instance_seed": 7}``)
or any plant spec (``{"plant": "learned", "model": {"kind": "paper"}}``: the paper's real-robot networks).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch

from core.data.format import Dataset, Run
from core.experiments.parts import (
    MODEL_DIRS,
    _controller_config,
    _experiment,
    comparable_planner,
    json_default,
    make_dataset,
    rig_spec,
)
from core.experiments.presets import PRESETS, Preset, PresetName, get_preset
from core.experiments.references import ReferenceSpec, make_reference
from core.experiments.runner import ExperimentResult
from core.plants.registry import PlantContext
from core.progress import ProgressCallback, ProgressEvent, sub_callback
from core.version import code_revision

#: Earlier name of :data:`core.experiments.presets.PRESETS` (scripts import it from here).
EXPERIMENT_PRESETS = PRESETS
#: Earlier name of :class:`core.experiments.presets.Preset`.
ExperimentPreset = Preset

#: The paper's Table 2 (hardware): surrogate vs combined.
PAPER_TABLE2: dict[str, dict[str, float]] = {
    "rig_surrogate": {"itae": 128.3496, "mean_error": 0.37820, "median_error": 0.31736, "step_time_ms": 0.6},
    "rig_combined": {"itae": 21.5252, "mean_error": 0.18180, "median_error": 0.03676, "step_time_ms": 0.9},
}


def _stage(progress: ProgressCallback | None, frac: float, msg: str) -> None:
    if progress is not None:
        progress(ProgressEvent(frac, msg))


def _model_size(model: Any) -> int:
    return sum(int(t.numel()) for t in model.parameters()) if isinstance(model, torch.nn.Module) else 0


def _eval_time_ms(model: Any, population: int, device: str, repeats: int = 5) -> float:
    """Median wall time of one batched model step over the population (ms)."""
    dev = torch.device(device)
    x = torch.zeros(population, 8, device=dev)
    x[:, :4] = 200.0
    u = torch.full((population, 4), 200.0, device=dev)
    model.step(x, u)
    times = []
    for _ in range(repeats):
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)
        t0 = time.perf_counter()
        model.step(x, u)
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def references(p: Preset, seed: int) -> dict[str, ReferenceSpec]:
    """The preset's references (:meth:`Preset.references`)."""
    return p.references(seed)


def run_experiments(
    models: dict[str, Any],
    spec_rig: dict[str, Any],
    p: Preset,
    seed: int,
    device: str,
    out: Path | None,
    progress: ProgressCallback | None = None,
    *,
    span: tuple[float, float] = (0.0, 1.0),
    only: tuple[str, ...] | None = None,
    context: PlantContext | None = None,
    planners: tuple[str, ...] = ("nempc",),
    loop: dict[str, Any] | None = None,
) -> tuple[dict[str, Any], dict[str, ExperimentResult], dict[str, ReferenceSpec]]:
    """The closed-loop experiments with one planner setting for every model.

    models: {"surrogate", "combined", "hybrid" (or None)} one-step models; spec_rig: the plant standing for the
    rig; out: where timeseries/<name>.csv go (None: not written); only: a subset of experiment names;
    planners: besides the preset's NEMPC, run Table 2's experiments (``rig_surrogate``, ``rig_combined``) with
    each of these planners at the same rollout budget, named ``<experiment>@<planner>``; loop: ``{"mode",
    "planning"}`` for every experiment (default: simulated time).
    Returns (metrics per experiment, results per experiment, the references used).
    """
    refs = references(p, seed)
    steps, sine, ramp = refs["steps"], refs["sine"], refs["ramp"]
    sur, comb, hyb, hist = (
        models["surrogate"],
        models["combined"],
        models.get("hybrid"),
        models.get("history"),
    )
    spec_analytical: dict[str, Any] = {"plant": "analytical"}
    plan: list[tuple[str, dict[str, Any], str, ReferenceSpec, bool]] = [
        ("sim_surrogate", spec_analytical, "surrogate", steps, False),
        ("rig_surrogate", spec_rig, "surrogate", steps, False),
        ("rig_combined", spec_rig, "combined", steps, False),
        ("rig_combined_sine", spec_rig, "combined", sine, False),
        ("rig_combined_ramp", spec_rig, "combined", ramp, False),
        ("rig_combined_sine_preview", spec_rig, "combined", sine, True),
        ("rig_combined_ramp_preview", spec_rig, "combined", ramp, True),
    ]
    if hyb is not None:
        plan.append(("rig_hybrid", spec_rig, "hybrid", steps, False))
    if hist is not None:
        plan.append(("rig_history", spec_rig, "history", steps, False))
    if only is not None:
        plan = [e for e in plan if e[0] in only]
    jobs: list[tuple[str, dict[str, Any], str, ReferenceSpec, bool, Any]] = [(*e, None) for e in plan]
    for kind in planners:
        if kind != "nempc":
            cfg = comparable_planner(kind, p, seed)
            jobs += [
                (f"{n}@{kind}", ps, k, r, pv, cfg) for n, ps, k, r, pv in plan if n in TABLE2_EXPERIMENTS
            ]
    in_memory = {"surrogate": sur, "combined": comb, "hybrid": hyb, "history": hist}
    weights = np.array([make_reference(job[3]).duration for job in jobs] or [1.0])
    lo, hi = span
    bounds = lo + (hi - lo) * np.concatenate([[0.0], np.cumsum(weights) / weights.sum()])
    experiments: dict[str, Any] = {}
    results: dict[str, ExperimentResult] = {}
    for i, (name, pspec, key, ref, preview, planner) in enumerate(jobs):
        t0 = time.perf_counter()
        _stage(progress, float(bounds[i]), f"experiment {name}")
        bundle = Path(out or ".") / "models" / MODEL_DIRS[key]
        res = _experiment(
            name,
            pspec,
            in_memory[key],
            ref,
            p,
            seed,
            device,
            preview=preview,
            progress=sub_callback(progress, float(bounds[i]), float(bounds[i + 1])),
            model_ref={"kind": "bundle", "path": str(bundle)},
            context=context,
            planner=planner,
            loop=loop,
        )
        if out is not None:
            res.write_csv(Path(out) / "timeseries" / f"{name}.csv")
            from core.data.mcap import save_plan

            save_plan(res.plan, Path(out) / "timeseries", f"{name}.plan.npy")  # for the MCAP export
        results[name] = res
        experiments[name] = {**res.metrics, "wall_s": time.perf_counter() - t0, "preview": preview,
                             "planner": (planner or _controller_config(p, seed)).planner,
                             # the model arithmetic that ran ("auto" resolved by the planner), the rollout
                             # model and its products' kernel (core.learning.fused)
                             "precision": (res.meta.get("controller") or {}).get("precision"),
                             "rollout_model": res.meta.get("rollout_model")}  # fmt: skip
        if loop is not None:  # real time: how much of the reference ran, and why a run ended early
            dt = float(res.meta.get("control_dt", p.control_dt))
            duration = float(res.meta.get("duration_s", make_reference(ref).duration))
            # the share of the reference's time that ran (plant time: a slipping plant clock takes more ticks)
            ran = float(res.t[-1]) + dt if len(res.t) else 0.0
            experiments[name]["completed_fraction"] = min(1.0, ran / duration) if duration else 1.0
            experiments[name]["safety_stop"] = res.meta.get("safety_stop")
            experiments[name]["plant_clock"] = res.meta.get("wall_clock")
    return experiments, results, refs


#: The experiments of Table 2, run with every planner of a comparison.
TABLE2_EXPERIMENTS = ("rig_surrogate", "rig_combined")


@dataclass
class Data:
    """Stage 1's output: the training runs (``analytical`` None when N_sim is reused) and the held-out runs."""

    analytical: Dataset | None
    rig: Dataset
    eval_analytical: Dataset
    eval_rig: Dataset


@dataclass
class Models:
    """Stage 2's output: the trained one-step models (on the device) and their training metrics."""

    surrogate: Any
    combined: Any
    hybrid: Any | None
    history: Any | None
    surrogate_metrics: dict[str, Any]
    error_metrics: dict[str, Any]

    def by_role(self) -> dict[str, Any]:
        return {"surrogate": self.surrogate, "combined": self.combined, "hybrid": self.hybrid,
                "history": self.history}  # fmt: skip


@dataclass
class ReproduceRun:
    """What one reproduce is: its preset, seed, device, plant standing for the rig, output and progress."""

    p: Preset
    seed: int
    device: str
    spec_rig: dict[str, Any]
    out: Path
    progress: ProgressCallback | None
    context: PlantContext | None = None
    wall: dict[str, float] = field(default_factory=dict)


def stage_data(r: ReproduceRun, *, reuse_surrogate: bool) -> Data:
    """1. datasets [0–0.15]: analytical runs (for N_sim) and rig runs (for N_err), plus held-out runs."""
    t0 = time.perf_counter()
    p, seed, progress = r.p, r.seed, r.progress
    spec_analytical: dict[str, Any] = {"plant": "analytical"}
    n_a, d_a = p.datasets["analytical"]
    n_r, d_r = p.datasets["rig"]
    _stage(progress, 0.0, "datasets: analytical")
    ds_a = (
        None
        if reuse_surrogate
        else make_dataset(spec_analytical, n_a, d_a, seed, sub_callback(progress, 0.0, 0.06))
    )
    _stage(progress, 0.06, "datasets: rig")
    ds_r = make_dataset(r.spec_rig, n_r, d_r, seed + 1, sub_callback(progress, 0.06, 0.12), r.context)
    if p.eval_runs > 0:
        ev_a = make_dataset(spec_analytical, p.eval_runs, p.eval_s, seed + 1000)
        ev_r = make_dataset(r.spec_rig, p.eval_runs, p.eval_s, seed + 1001, context=r.context)
    else:  # smoke: the open-loop checks score the training runs
        ev_a = ds_a if ds_a is not None else make_dataset(spec_analytical, 1, p.eval_s, seed + 1000)
        ev_r = ds_r
    from core.data.format import save_dataset

    for name, ds in (("analytical", ds_a), ("rig", ds_r), ("eval_analytical", ev_a), ("eval_rig", ev_r)):
        if ds is not None and (p.eval_runs > 0 or not name.startswith("eval")):
            save_dataset(ds, r.out / "datasets" / name)
    r.wall["datasets_s"] = time.perf_counter() - t0
    return Data(ds_a, ds_r, ev_a, ev_r)


def stage_train(
    r: ReproduceRun,
    data: Data,
    surrogate_bundle: str | Path | None,
    combined_bundle: str | Path | None = None,
) -> Models:
    """2. N_sim [0.15–0.40] on the analytical runs; N_err [0.40–0.55] on the rig runs on top of N_sim (the combined
    model, Eq. 9); analytical + N_err [0.55–0.62] (the hybrid); the state-history N_err when ``error_history`` > 1.
    Every model is saved as a bundle under ``out/models`` (:data:`MODEL_DIRS`). ``combined_bundle``: reuse this
    N_sim + N_err bundle instead of training N_err (e.g. the same models in simulated and in real time)."""
    from core.learning.bundle import save_bundle
    from core.learning.loader import BundleModelRef, load_model
    from core.learning.train import train_error, train_surrogate
    from core.physics.model import AnalyticalStepModel

    p, seed, device, progress, models_dir = r.p, r.seed, r.device, r.progress, r.out / "models"
    t0 = time.perf_counter()
    sim_model: Any
    if data.analytical is not None:
        _stage(progress, 0.15, "training N_sim")
        tr_sim = train_surrogate(
            data.analytical,
            preset=p.name,
            seed=seed,
            device=device,
            progress=sub_callback(progress, 0.15, 0.4),
        )
        sim_model, sim_metrics = tr_sim.model, tr_sim.metrics
        save_bundle(
            sim_model, models_dir / MODEL_DIRS["surrogate"], {**tr_sim.metadata, "metrics": sim_metrics}
        )
    else:
        sim_model = load_model(BundleModelRef(path=str(surrogate_bundle)))
        sim_metrics = {
            "reused_bundle": str(surrogate_bundle),
            **getattr(sim_model, "metadata", {}).get("metrics", {}),
        }
    surrogate = sim_model.to(device).eval()
    r.wall["train_surrogate_s"] = time.perf_counter() - t0

    def train(role: str, base: Any, lo: float, hi: float, message: str, **kw: Any) -> Any:
        t1 = time.perf_counter()
        _stage(progress, lo, message)
        tr = train_error(data.rig, base, preset=p.name, seed=seed, device=device,
                         progress=sub_callback(progress, lo, hi), **kw)  # fmt: skip
        save_bundle(tr.model, models_dir / MODEL_DIRS[role], {**tr.metadata, "metrics": tr.metrics})
        r.wall[
            {"combined": "train_error_s", "hybrid": "train_hybrid_s", "history": "train_error_history_s"}[
                role
            ]
        ] = time.perf_counter() - t1
        return tr

    if combined_bundle is not None:
        comb = load_model(BundleModelRef(path=str(combined_bundle)))
        tr_err = SimpleNamespace(
            model=comb,
            metrics={
                "reused_bundle": str(combined_bundle),
                **getattr(comb, "metadata", {}).get("metrics", {}),
            },
        )
        save_bundle(comb, models_dir / MODEL_DIRS["combined"], {**getattr(comb, "metadata", {})})
    else:
        tr_err = train("combined", sim_model, 0.4, 0.55, "training N_err (combined)")
    hybrid = history = None
    if p.hybrid:  # 4 RK4 steps per 0.02 s inside: 5x cheaper in NEMPC
        base = AnalyticalStepModel(dt_sim=p.hybrid_dt_sim)
        hi = 0.60 if p.error_history > 1 else 0.62
        hybrid = train("hybrid", base, 0.55, hi, "training N_err on the analytical model (hybrid)").model
        hybrid = hybrid.to(device).eval()
    if p.error_history > 1:
        lo = 0.60 if p.hybrid else 0.55
        msg = f"training N_err with the last {p.error_history} states (variant)"
        history = (
            train("history", sim_model, lo, 0.62, msg, state_history=p.error_history).model.to(device).eval()
        )
    return Models(surrogate, tr_err.model.to(device).eval(), hybrid, history, sim_metrics, tr_err.metrics)


def stage_checks(r: ReproduceRun, data: Data, m: Models) -> tuple[dict[str, Any], dict[str, Any]]:
    """3. open-loop model checks: 2 s angle MAE against the analytical model and the rig; ``variants``: the
    paper's combined model against each beyond-the-paper variant on the held-out rig runs."""
    from core.learning.evaluate import rollout_angle_mae
    from core.physics.model import AnalyticalStepModel

    t0 = time.perf_counter()
    _stage(r.progress, 0.62, "open-loop model checks")
    ev_a, ev_r = data.eval_analytical.runs, data.eval_rig.runs
    horizon_s = min(2.0, min(run.t[-1] for run in ev_r) / 2)
    checks: dict[str, Any] = {
        "surrogate_vs_analytical_angle_mae_2s": rollout_angle_mae(m.surrogate, ev_a, horizon_s),
        "surrogate_vs_rig_angle_mae_2s": rollout_angle_mae(m.surrogate, ev_r, horizon_s),
        "combined_vs_rig_angle_mae_2s": rollout_angle_mae(m.combined, ev_r, horizon_s),
        "analytical_vs_rig_angle_mae_2s": rollout_angle_mae(AnalyticalStepModel(), ev_r, horizon_s),
        "horizon_s": horizon_s,
        "surrogate_params": _model_size(m.surrogate),
        "combined_params": _model_size(m.combined),
        "surrogate_train": m.surrogate_metrics,
        "error_train": m.error_metrics,
    }
    if m.hybrid is not None:
        checks["hybrid_vs_rig_angle_mae_2s"] = rollout_angle_mae(m.hybrid, ev_r, horizon_s)
    variant_models: dict[str, Any] = {"paper": m.combined, "no_guards": m.combined.with_guards(False)}
    if m.hybrid is not None:
        variant_models["hybrid"] = m.hybrid
    if m.history is not None:
        variant_models[f"history_{r.p.error_history}"] = m.history
    variants = _variants(variant_models, ev_r, horizon_s)
    r.wall["model_checks_s"] = time.perf_counter() - t0
    return checks, variants


def stage_report(
    r: ReproduceRun, m: Models, ran: dict[str, Any], refs: dict[str, ReferenceSpec], checks: dict[str, Any],
    variants: dict[str, Any], t_all: float,
) -> dict[str, Any]:  # fmt: skip
    """5. ``results.json`` and ``table2.md``: Table 2, the improvements, the model checks and the timing."""
    p = r.p

    def improvement(a: str, b: str) -> dict[str, float]:
        if a not in ran or b not in ran:
            return {}
        ma, mb = ran[a], ran[b]
        keys = ("mean_error", "median_error", "std_error", "itae")
        return {k: 1.0 - mb[k] / ma[k] if ma[k] > 0 else float("nan") for k in keys}

    timing = {
        "surrogate_eval_ms": _eval_time_ms(m.surrogate, p.population, r.device),
        "combined_eval_ms": _eval_time_ms(m.combined, p.population, r.device),
        "population": p.population,
        "threads": torch.get_num_threads(),
        **r.wall,
        "total_s": time.perf_counter() - t_all,
    }
    result: dict[str, Any] = {
        "preset": p.name,
        "seed": r.seed,
        "device": r.device,
        "rig": r.spec_rig,
        "meaningless": p.meaningless,
        "note": "smoke preset: tiny data, models and runs; the numbers mean nothing" if p.meaningless else "",
        "controller": _controller_config(p, r.seed).model_dump(mode="json"),
        "experiment_preset": p.model_dump(mode="json", include=PRESET_SUMMARY),
        "references": {k: make_reference(ref).describe() for k, ref in refs.items()},
        "experiments": ran,
        "improvement": improvement("rig_surrogate", "rig_combined"),
        # beyond the paper, closed loop on the same step reference: each variant against the paper's N_err
        "improvement_variants": {
            name: improvement("rig_combined", f"rig_{name}")
            for name in ("hybrid", "history")
            if f"rig_{name}" in ran
        },
        "improvement_preview": {
            "sine": improvement("rig_combined_sine", "rig_combined_sine_preview"),
            "ramp": improvement("rig_combined_ramp", "rig_combined_ramp_preview"),
        },
        "models": checks,
        "variants": variants,
        "timing": timing,
        "paper_table2": PAPER_TABLE2,
        "code_revision": code_revision(),
    }
    if m.hybrid is not None:
        result["improvement_hybrid"] = improvement("rig_surrogate", "rig_hybrid")
    (r.out / "results.json").write_text(json.dumps(result, indent=2, default=json_default))
    (r.out / "table2.md").write_text(table2_markdown(result))
    return result


#: The preset fields results.json records under ``experiment_preset`` (beside the planner under ``controller``).
PRESET_SUMMARY = {"name", "n_steps", "hold_s", "step_bound", "wave_s", "eval_runs", "eval_s", "hybrid",
                  "hybrid_dt_sim", "error_history", "meaningless"}  # fmt: skip


def reproduce(
    preset: PresetName = "smoke",
    out: str | Path = "out/reproduce",
    seed: int = 0,
    device: str = "cpu",
    rig: dict[str, Any] | None = None,
    progress: ProgressCallback | None = None,
    *,
    threads: int | None = 1,
    figures: bool = True,
    hybrid: bool | None = None,
    surrogate_bundle: str | Path | None = None,
    experiments: tuple[str, ...] | None = None,
    error_history: int | None = None,
    context: PlantContext | None = None,
    planners: tuple[str, ...] = ("nempc",),
    mode: str = "simulated",
    planning: str = "sync",
    adapt: dict[str, Any] | None = None,
    planner_budgets: tuple[int, ...] | None = None,
    combined_bundle: str | Path | None = None,
    max_plan_age_s: float | None = None,
    delay_compensation: bool = False,
    precision: str | None = None,
) -> dict[str, Any]:
    """Run the pipeline (module docstring) and return the content of ``out/results.json``.

    rig: the plant standing for the rig (a plant spec, or RigConfig overrides); threads: torch CPU threads (1 by
    default: on a shared 2-core machine one thread avoids OpenMP spin contention; None keeps torch's setting);
    hybrid: train and run the analytical + N_err model (None: the preset's choice); surrogate_bundle: reuse this
    N_sim bundle (skips the analytical data and N_sim's training); combined_bundle: reuse this N_sim + N_err bundle
    (skips N_err's training; with ``surrogate_bundle`` its N_sim); experiments: run only these closed-loop
    experiments; error_history: k > 1 also trains the state-history N_err (None: the preset's choice; 1: off);
    context: where a plant spec's references resolve (the paper's networks, record ids, a robot's registry);
    planners: also run Table 2's experiments with these planners (``nempc``, ``mppi``, ``cem``, ``ps``) at the
    preset's rollout budget; mode / planning: every experiment in ``simulated`` time (the paper's numbers) or in
    ``realtime`` against plants stepping on the wall clock, ``sync`` or ``async`` (docs/realtime.md);
    max_plan_age_s: the asynchronous loop's stale-plan bound (s; default: the planner's horizon);
    delay_compensation: its planner plans from the state predicted at the plan's first tick (default: the measured).
    precision: the planner's model precision for every experiment (``float32``, ``bfloat16``, ``auto``;
    :class:`~core.control.config.NEMPCConfig`; None: the preset's, float32), recorded with each experiment's
    controller (issue 14: Table 2 in bfloat16 beside float32's seed-to-seed spread).
    With several planners, ``figures/planner_compute.png`` and ``planner_compute.json`` (quality against compute,
    :mod:`core.experiments.planner_figures`) at the preset's budget; ``planner_budgets``: also at these rollout
    budgets, with the combined model on the rig (4 planners × budgets more experiments).
    adapt: instead, the adaptation experiment on a drifting rig (:func:`core.experiments.adapt.adapt`; its keyword
    arguments: ``drift``, ``refit``, ``steps``, ``combined_bundle``; ``mode``, ``planning``, ``max_plan_age_s`` and
    ``delay_compensation`` are passed on: in real time its three runs go one after another); returns
    ``out/adapt.json``'s content.
    """
    if adapt is not None:  # the combined model frozen / refit online / retrained offline on a drifting rig
        from core.experiments.adapt import adapt as run_adapt

        return run_adapt(preset, out, seed, device, rig, progress, surrogate_bundle=surrogate_bundle,
                         threads=threads, context=context, mode=mode, planning=planning,
                         max_plan_age_s=max_plan_age_s, delay_compensation=delay_compensation,
                         **adapt)  # fmt: skip
    if mode not in ("simulated", "realtime"):
        raise ValueError(f"mode: {mode!r} is not simulated or realtime")
    if combined_bundle is not None and surrogate_bundle is None:
        raise ValueError("combined_bundle: reuse the N_sim it was trained on too (surrogate_bundle)")
    # real time: the rig steps in its own process, as a robot runs beside its controller (no shared interpreter lock)
    loop: dict[str, Any] | None = None
    if mode == "realtime":
        loop = {"mode": mode, "planning": planning, "plant_process": True}
        if max_plan_age_s is not None:  # the asynchronous loop's stale-plan bound (default: the horizon)
            loop["max_plan_age_s"] = max_plan_age_s
        if delay_compensation:
            loop["delay_compensation"] = True
    elif max_plan_age_s is not None:
        raise ValueError("max_plan_age_s: only in real time (mode = realtime, planning = async)")
    p = get_preset(preset)
    if precision is not None:  # validated by NEMPCConfig (a bad value names the field)
        p = p.with_(planner={**p.planner.model_dump(), "precision": precision})
    if hybrid is not None:
        p = p.with_(hybrid=hybrid)
    if error_history is not None:
        p = p.with_(error_history=error_history)
    old_threads = torch.get_num_threads()
    if threads is not None and device == "cpu":
        torch.set_num_threads(threads)
    t_all = time.perf_counter()
    r = ReproduceRun(p, seed, device, rig_spec(rig), Path(out), progress, context)
    (r.out / "timeseries").mkdir(parents=True, exist_ok=True)
    try:
        data = stage_data(r, reuse_surrogate=surrogate_bundle is not None)
        models = stage_train(r, data, surrogate_bundle, combined_bundle)
        checks, variants = stage_checks(r, data, models)
        # 4. closed loop [0.62–0.99]: one planner setting for every model
        ran, results, refs = run_experiments(
            models.by_role(),
            r.spec_rig,
            p,
            seed,
            device,
            r.out,
            progress,
            span=(0.62, 0.99),
            only=experiments,
            context=context,
            planners=planners,
            loop=loop,
        )
        r.wall.update({f"{name}_s": m["wall_s"] for name, m in ran.items()})
        result = stage_report(r, models, ran, refs, checks, variants, t_all)
        if figures:
            _stage(progress, 0.99, "figures")
            from core.experiments.figures import write_figures

            write_figures(results, r.out / "figures")
        if len(planners) > 1:  # quality against compute per planner (issue 15)
            from core.experiments import planner_figures as pf

            points = pf.points_from_experiments(ran, p, seed)
            for budget in sorted(set(planner_budgets or ()) - {p.population}):
                _stage(progress, 0.99, f"planners at {budget} rollouts per step")
                points += pf.sweep({"combined": models.combined}, r.spec_rig, p, seed, device, [budget],
                                   planners, out=r.out, context=context)  # fmt: skip
            pf.write_planner_figure(points, r.out / "figures", json_dir=r.out,
                                    meta={"preset": p.name, "seed": seed, "rig": r.spec_rig,
                                          "machine": pf.machine()}, png=figures)  # fmt: skip
        _stage(progress, 1.0, f"done in {time.perf_counter() - t_all:.0f} s")
        return result
    finally:
        torch.set_num_threads(old_threads)


def _variants(models: dict[str, Any], runs: list[Run], horizon_s: float) -> dict[str, Any]:
    """The paper's combined model (``paper``) and each beyond-the-paper variant, open loop on held-out rig runs
    from their true states: angle MAE (rad) and pressure MAE (kPa) over the horizon, and the ratio to ``paper``."""
    from core.learning.evaluate import horizon_errors
    from core.state import ANGLES, PRESSURES

    n = max(1, round(horizon_s / 0.02))
    out: dict[str, Any] = {"horizon_s": horizon_s}
    for name, model in models.items():
        err = horizon_errors(model, runs, n)
        out[name] = {
            "angle_mae": float(err[:, ANGLES].mean()),
            "pressure_mae": float(err[:, PRESSURES].mean()),
            "state_history": int(getattr(model, "history", 1)),
            "guards": bool(getattr(getattr(model, "guards", None), "enabled", False)),
        }
    base = out["paper"]["angle_mae"]
    for name in models:
        out[name]["angle_mae_ratio_to_paper"] = out[name]["angle_mae"] / base if base > 0 else float("nan")
    return out


def _fmt(v: float | None, d: int = 4) -> str:
    """A table cell: ``v`` with ``d`` decimals, "—" where there is none."""
    return "—" if v is None else f"{v:.{d}f}"


def _stop_text(stop: dict[str, Any]) -> str:
    """A safety stop in one cell: its kind, the plant time and the reason ('' when the run was not stopped)."""
    if not stop:
        return ""
    t = stop.get("t_robot")
    at = f" at t = {t:.2f} s" if isinstance(t, int | float) else ""
    return f"{stop.get('kind', 'stop')}{at}: {stop.get('reason', '')}".replace("|", "/")


def table2_markdown(result: dict[str, Any]) -> str:
    """Table 2's layout with the paper's hardware numbers beside ours."""
    ex = result["experiments"]
    lines = [
        f"# Table 2 — NEMPC with and without error compensation (preset {result['preset']}, seed {result['seed']})",
        "",
    ]
    if result.get("meaningless"):
        lines += ["**Smoke preset: tiny data, models and runs — these numbers mean nothing.**", ""]
    lines += [
        f"Rig: `{json.dumps(result['rig'])}`. Paper: hardware, GTX 1080 Ti. Ours: the rig, "
        f"{result['timing'].get('threads', '?')} CPU thread(s) on a shared machine, population "
        f"{result['controller']['population']}.",
        "",
        "| model | ITAE (ours) | ITAE (paper) | mean error (ours) | mean (paper) | median error (ours) | "
        "median (paper) | std (ours) | step time ms (ours) | step time ms (paper) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, label in (
        ("rig_surrogate", "N_sim"),
        ("rig_combined", "N_sim + N_err"),
        ("rig_hybrid", "analytical + N_err"),
    ):
        if key not in ex:
            continue
        m, pp = ex[key], PAPER_TABLE2.get(key, {})
        lines.append(
            f"| {label} | {_fmt(m['itae'])} | {_fmt(pp.get('itae'))} | {_fmt(m['mean_error'])} | "
            f"{_fmt(pp.get('mean_error'))} | {_fmt(m['median_error'])} | {_fmt(pp.get('median_error'))} | "
            f"{_fmt(m['std_error'])} | {_fmt(m.get('step_time_ms_median'), 2)} | {_fmt(pp.get('step_time_ms'), 1)} |"
        )
    realtime = {k: m for k, m in ex.items() if "completed_fraction" in m}
    if realtime:  # real-time runs: the timing bars of docs/realtime.md, and any run that stopped early
        lines += [
            "",
            "Real time (wall clock, docs/realtime.md): plan age in control periods; a run that stopped early "
            "covers only part of its reference and is not comparable.",
            "",
            "| experiment | ran | deadline misses | ticks skipped | plan age p99 (periods) | latency p99 ms | "
            "jitter p99 ms | plant clock slip s | stop |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        period_ms = 1e3 * float(result["controller"].get("control_dt", 0.02))
        for key, m in realtime.items():
            stop = m.get("safety_stop") or {}
            age = m.get("plan_age_p99_ms")
            slip = (m.get("plant_clock") or {}).get("slip_s")
            lines.append(
                f"| {key} | {100 * m['completed_fraction']:.0f} % | {_fmt(m.get('deadline_misses'), 0)} | "
                f"{_fmt(m.get('ticks_skipped'), 0)} | {_fmt(None if age is None else age / period_ms, 2)} | "
                f"{_fmt(m.get('latency_p99_ms'), 1)} | {_fmt(m.get('jitter_p99_ms'), 1)} | {_fmt(slip, 3)} | "
                f"{_stop_text(stop)} |"
            )
    imp = result["improvement"]
    if imp:
        lines += [
            "",
            f"Combined vs surrogate: ITAE {-100 * imp['itae']:+.0f} %, mean {-100 * imp['mean_error']:+.0f} %, "
            f"median {-100 * imp['median_error']:+.0f} % (paper: −83 %, −52 %, −88 %).",
        ]
    lines += [
        "",
        "Units: errors in rad (‖(Δu, Δv)‖ per control step); ITAE Σ_steps ∫(t − t_step)·|e| dt in rad·s² "
        "(the paper writes rad²s); our step time is the median wall time of one NEMPC step.",
        "",
        "| other experiments | mean | median | std | ITAE |",
        "|---|---|---|---|---|",
    ]
    for key, m in ex.items():
        if key in ("rig_surrogate", "rig_combined", "rig_hybrid") or "@" in key:
            continue
        lines.append(
            f"| {key} | {m['mean_error']:.4f} | {m['median_error']:.4f} | {m['std_error']:.4f} | {m['itae']:.4f} |"
        )
    compared = sorted({k.split("@", 1)[1] for k in ex if "@" in k})
    if compared:  # Table 2 per planner × model, at the same rollout budget
        lines += [
            "",
            f"Table 2 per planner (same references, seed and rollout budget, {result['controller']['population']} "
            "sequences per step):",
            "",
            "| planner | model | ITAE | mean error | median error | step time ms |",
            "|---|---|---|---|---|---|",
        ]
        for planner in ["nempc", *compared]:
            for key, label in (("rig_surrogate", "N_sim"), ("rig_combined", "N_sim + N_err")):
                m = ex.get(key if planner == "nempc" else f"{key}@{planner}")
                if m is not None:
                    lines.append(
                        f"| {planner} | {label} | {m['itae']:.4f} | {m['mean_error']:.4f} | "
                        f"{m['median_error']:.4f} | {m.get('step_time_ms_median', float('nan')):.2f} |"
                    )
    return "\n".join(lines) + "\n"
