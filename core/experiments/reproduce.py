"""``softmpc reproduce``: the whole method from data to the paper's Table 2 in one call.

Stages (progress fractions in brackets):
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

``rig`` overrides go to every use of the rig (data and experiments); ``{"plant": "learned", "dlmpc_dir": DIR}``
puts the learned-model plant (the paper's real-robot networks) in the rig's place.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from core.control import NEMPC, NEMPCConfig
from core.data.format import Dataset, Run
from core.experiments.references import RampReference, Reference, SineReference, random_steps
from core.experiments.runner import ExperimentResult, run_closed_loop
from core.plants.base import Plant
from core.progress import ProgressCallback, ProgressEvent, sub_callback
from core.version import code_revision

PresetName = Literal["smoke", "quick", "paper"]

#: The paper's Table 2 (hardware): surrogate vs combined.
PAPER_TABLE2: dict[str, dict[str, float]] = {
    "rig_surrogate": {"itae": 128.3496, "mean_error": 0.37820, "median_error": 0.31736, "step_time_ms": 0.6},
    "rig_combined": {"itae": 21.5252, "mean_error": 0.18180, "median_error": 0.03676, "step_time_ms": 0.9},
}


class ExperimentPreset(BaseModel):
    """Closed-loop settings of a reproduce preset (the same controller for every model)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    population: int = Field(ge=8)
    horizon: int = Field(5, ge=1)
    knots: int = Field(1, ge=1)
    control_dt: float = Field(gt=0)
    n_steps: int = Field(ge=1, description="Random step targets in the step reference.")
    hold_s: float = Field(gt=0, description="Hold time of each step (s).")
    step_bound: float = Field(1.0, gt=0, description="Step targets uniform in ±bound rad.")
    wave_s: float = Field(gt=0, description="Duration of the sine and ramp references (s).")
    eval_runs: int = Field(
        2,
        ge=0,
        description="Held-out runs per plant for the open-loop checks (0: score on the training runs).",
    )
    eval_s: float = Field(gt=0, description="Duration of each held-out run (s).")
    hybrid: bool = True
    hybrid_dt_sim: float = Field(
        0.005, gt=0, le=0.02, description="RK4 step (s) of the analytical base inside the hybrid model."
    )
    error_history: int = Field(
        1,
        ge=1,
        le=10,
        description="k > 1: also train N_err on the last k states (beyond the paper) and compare it open loop "
        "with the paper's N_err (k = 1) in results.json's variants.",
    )
    meaningless: bool = False


EXPERIMENT_PRESETS: dict[str, ExperimentPreset] = {
    "smoke": ExperimentPreset(
        population=48,
        control_dt=0.02,
        n_steps=2,
        hold_s=1.0,
        wave_s=2.0,
        eval_runs=0,
        eval_s=3.0,
        hybrid=False,
        error_history=3,
        meaningless=True,
    ),
    "quick": ExperimentPreset(
        population=400,
        control_dt=0.02,
        n_steps=8,
        hold_s=4.0,
        wave_s=20.0,
        eval_s=30.0,
        hybrid=False,
        error_history=5,
    ),
    "paper": ExperimentPreset(
        population=1500, control_dt=0.01, n_steps=12, hold_s=4.0, wave_s=40.0, eval_s=60.0, error_history=3
    ),
}


def rig_spec(rig: dict[str, Any] | None) -> dict[str, Any]:
    """The plant spec that stands for the rig: ``{"plant": "rig", **overrides}`` or a given learned/other plant."""
    rig = dict(rig or {})
    if "plant" in rig:
        return rig
    return {"plant": "rig", **rig}


def build_plant(spec: dict[str, Any]) -> Plant:
    """``core.plants.factory.make_plant(spec)``: a plant from its spec (the analytical plant without it)."""
    try:
        from core.plants.factory import make_plant
    except ImportError:
        if spec.get("plant") == "analytical":
            from core.physics.params import JointParams
            from core.plants.analytical import AnalyticalPlant

            return AnalyticalPlant(JointParams(**spec.get("params", {})), record=False)
        if spec.get("plant") == "rig":
            from core.plants.rig import RigConfig, RigPlant

            return RigPlant(RigConfig(**{k: v for k, v in spec.items() if k != "plant"}))
        raise
    return make_plant(spec)


def make_dataset(
    spec: dict[str, Any], runs: int, duration_s: float, seed: int, progress: ProgressCallback | None = None
) -> Dataset:
    """Runs from any plant spec: :func:`core.data.generate.generate_dataset` for the analytical model and the
    rig; for other plants (the learned plant) the rig's default command signal, held per plant step, logged on
    the plant's own grid with measured and true states."""
    from core.data.generate import DEFAULT_SIGNALS, generate_dataset, run_seeds

    if spec.get("plant") in ("analytical", "rig"):
        return generate_dataset(spec, runs, duration_s, seed, progress=progress)
    if spec.get("plant") == "hardware":  # a real robot: square waves, robot timestamps, resampled to 1 ms
        from core.hardware.collect import collect_dataset
        from core.hardware.plant import HardwarePlant

        robot = HardwarePlant({k: v for k, v in spec.items() if k != "plant"})
        try:
            return collect_dataset(robot, runs, duration_s, seed, progress=progress)
        finally:
            robot.close()
    from core.signals import make_signal

    plant = build_plant(spec)
    out: list[Run] = []
    seeds = run_seeds(seed, runs)
    try:
        for i, s in enumerate(seeds):
            sig = make_signal(DEFAULT_SIGNALS["rig"], duration_s, s)
            n = round(duration_s / plant.dt)
            t = plant.dt * np.arange(n + 1)
            u = np.asarray(sig(t), dtype=float)
            x = np.zeros((n + 1, 8))
            xt = np.zeros((n + 1, 8))
            plant.reset(seed=s)
            for k in range(n + 1):
                x[k] = plant.measure().x
                truth = plant.ground_truth()
                xt[k] = x[k] if truth is None else truth
                if k < n:
                    plant.step(u[k], plant.dt)
            out.append(Run(t, u, x, xt, f"run_{i:03d}"))
            if progress is not None:
                progress(ProgressEvent((i + 1) / runs, f"run {i + 1}/{runs}"))
    finally:
        plant.close()
    meta = {"plant": plant.describe(), "signal": DEFAULT_SIGNALS["rig"], "seed": seed, "run_seeds": seeds,
            "duration_s": duration_s, "dt": plant.dt, "code_revision": code_revision()}  # fmt: skip
    return Dataset(out, meta)


def _stage(progress: ProgressCallback | None, frac: float, msg: str) -> None:
    if progress is not None:
        progress(ProgressEvent(frac, msg))


def _controller_config(p: ExperimentPreset, seed: int) -> NEMPCConfig:
    return NEMPCConfig(
        population=p.population, horizon=p.horizon, knots=p.knots, control_dt=p.control_dt, seed=seed
    )


def _experiment(
    name: str,
    plant_spec: dict[str, Any],
    model: Any,
    reference: Reference,
    p: ExperimentPreset,
    seed: int,
    device: str,
    *,
    preview: bool = False,
    progress: ProgressCallback | None = None,
) -> ExperimentResult:
    plant = build_plant(plant_spec)
    try:
        control_dt = p.control_dt
        if plant.dt > control_dt + 1e-12:  # e.g. the learned plant steps at 0.02 s
            control_dt = math.ceil(plant.dt / control_dt - 1e-9) * control_dt
        cfg = _controller_config(p, seed).model_copy(update={"control_dt": control_dt})
        ctrl = NEMPC(model, cfg, device)
        return run_closed_loop(
            plant,
            ctrl,
            reference,
            control_dt=control_dt,
            preview=preview,
            seed=seed,
            name=name,
            progress=progress,
            mode="realtime" if plant.kind == "hardware" else "simulated",  # a robot runs on the wall clock
        )
    finally:
        plant.close()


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


def references(p: ExperimentPreset, seed: int) -> dict[str, Reference]:
    """The preset's references: seeded random steps, sines and ramps (triangle waves)."""
    return {
        "steps": random_steps(p.n_steps, p.hold_s, seed, p.step_bound),
        "sine": SineReference((0.6, 0.6), (0.1, 0.15), p.wave_s, phase=(0.0, math.pi / 2)),
        "ramp": RampReference((0.6, 0.6), (p.wave_s / 2, p.wave_s / 1.5), p.wave_s),
    }


def run_experiments(
    models: dict[str, Any],
    spec_rig: dict[str, Any],
    p: ExperimentPreset,
    seed: int,
    device: str,
    out: Path | None,
    progress: ProgressCallback | None = None,
    *,
    span: tuple[float, float] = (0.0, 1.0),
    only: tuple[str, ...] | None = None,
) -> tuple[dict[str, Any], dict[str, ExperimentResult], dict[str, Reference]]:
    """The closed-loop experiments with one controller setting for every model.

    models: {"surrogate", "combined", "hybrid" (or None)} one-step models; spec_rig: the plant standing for the
    rig; out: where timeseries/<name>.csv go (None: not written); only: a subset of experiment names.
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
    plan: list[tuple[str, dict[str, Any], Any, Reference, bool]] = [
        ("sim_surrogate", spec_analytical, sur, steps, False),
        ("rig_surrogate", spec_rig, sur, steps, False),
        ("rig_combined", spec_rig, comb, steps, False),
        ("rig_combined_sine", spec_rig, comb, sine, False),
        ("rig_combined_ramp", spec_rig, comb, ramp, False),
        ("rig_combined_sine_preview", spec_rig, comb, sine, True),
        ("rig_combined_ramp_preview", spec_rig, comb, ramp, True),
    ]
    if hyb is not None:
        plan.append(("rig_hybrid", spec_rig, hyb, steps, False))
    if hist is not None:
        plan.append(("rig_history", spec_rig, hist, steps, False))
    if only is not None:
        plan = [e for e in plan if e[0] in only]
    weights = np.array([ref.duration for *_, ref, _ in plan] or [1.0])
    lo, hi = span
    bounds = lo + (hi - lo) * np.concatenate([[0.0], np.cumsum(weights) / weights.sum()])
    experiments: dict[str, Any] = {}
    results: dict[str, ExperimentResult] = {}
    for i, (name, pspec, model, ref, preview) in enumerate(plan):
        t0 = time.perf_counter()
        _stage(progress, float(bounds[i]), f"experiment {name}")
        res = _experiment(
            name,
            pspec,
            model,
            ref,
            p,
            seed,
            device,
            preview=preview,
            progress=sub_callback(progress, float(bounds[i]), float(bounds[i + 1])),
        )
        if out is not None:
            res.write_csv(Path(out) / "timeseries" / f"{name}.csv")
        results[name] = res
        experiments[name] = {**res.metrics, "wall_s": time.perf_counter() - t0, "preview": preview}
    return experiments, results, refs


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
) -> dict[str, Any]:
    """Run the pipeline (module docstring) and return the content of ``out/results.json``.

    threads: torch CPU threads (1 by default: on a shared 2-core machine one thread avoids OpenMP spin
    contention and was 5–15× faster per generation here; None keeps torch's setting). hybrid: train and run
    the analytical + N_err model (None: the preset's choice; its training is the slowest stage on a CPU).
    surrogate_bundle: reuse this N_sim bundle (skips the analytical training data and N_sim's training);
    experiments: run only these closed-loop experiments (names as in the module docstring).
    error_history: k > 1 also trains the state-history N_err variant (None: the preset's choice; 1: off).
    """
    from core.data.format import save_dataset
    from core.data.presets import DATASET_PRESETS
    from core.learning.bundle import load_bundle, save_bundle
    from core.learning.evaluate import rollout_angle_mae
    from core.learning.train import train_error, train_surrogate
    from core.physics.model import AnalyticalStepModel

    if preset not in EXPERIMENT_PRESETS:
        raise ValueError(f"preset: {preset!r} is not one of {sorted(EXPERIMENT_PRESETS)}")
    old_threads = torch.get_num_threads()
    if threads is not None and device == "cpu":
        torch.set_num_threads(threads)
    t_all = time.perf_counter()
    out = Path(out)
    (out / "timeseries").mkdir(parents=True, exist_ok=True)
    p = EXPERIMENT_PRESETS[preset]
    if hybrid is not None:
        p = p.model_copy(update={"hybrid": hybrid})
    if error_history is not None:
        p = ExperimentPreset.model_validate({**p.model_dump(), "error_history": error_history})
    spec_rig = rig_spec(rig)
    spec_analytical: dict[str, Any] = {"plant": "analytical"}
    wall: dict[str, float] = {}
    try:
        # 1. datasets ---------------------------------------------------------------------------------
        t0 = time.perf_counter()
        n_a, d_a = DATASET_PRESETS[preset]["analytical"]
        n_r, d_r = DATASET_PRESETS[preset]["rig"]
        _stage(progress, 0.0, "datasets: analytical")
        ds_a = (
            make_dataset(spec_analytical, n_a, d_a, seed, sub_callback(progress, 0.0, 0.06))
            if surrogate_bundle is None
            else None
        )
        _stage(progress, 0.06, "datasets: rig")
        ds_r = make_dataset(spec_rig, n_r, d_r, seed + 1, sub_callback(progress, 0.06, 0.12))
        if p.eval_runs > 0:
            ev_a = make_dataset(spec_analytical, p.eval_runs, p.eval_s, seed + 1000)
            ev_r = make_dataset(spec_rig, p.eval_runs, p.eval_s, seed + 1001)
        else:  # smoke: the open-loop checks score the training runs
            ev_a = ds_a if ds_a is not None else make_dataset(spec_analytical, 1, p.eval_s, seed + 1000)
            ev_r = ds_r
        for name, ds in (("analytical", ds_a), ("rig", ds_r), ("eval_analytical", ev_a), ("eval_rig", ev_r)):
            if ds is not None and (p.eval_runs > 0 or not name.startswith("eval")):
                save_dataset(ds, out / "datasets" / name)
        wall["datasets_s"] = time.perf_counter() - t0

        # 2. models -----------------------------------------------------------------------------------
        t0 = time.perf_counter()
        sim_model: Any
        if ds_a is not None:
            _stage(progress, 0.15, "training N_sim")
            tr_sim = train_surrogate(
                ds_a, preset=preset, seed=seed, device=device, progress=sub_callback(progress, 0.15, 0.4)
            )
            sim_model, sim_metrics = tr_sim.model, tr_sim.metrics
            save_bundle(sim_model, out / "models" / "surrogate", {**tr_sim.metadata, "metrics": sim_metrics})
        else:
            sim_model = load_bundle(Path(str(surrogate_bundle)))
            sim_metrics = {
                "reused_bundle": str(surrogate_bundle),
                **getattr(sim_model, "metadata", {}).get("metrics", {}),
            }
        surrogate = sim_model.to(device).eval()
        wall["train_surrogate_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        _stage(progress, 0.4, "training N_err (combined)")
        tr_err = train_error(
            ds_r,
            sim_model,
            preset=preset,
            seed=seed,
            device=device,
            progress=sub_callback(progress, 0.4, 0.55),
        )
        combined = tr_err.model.to(device).eval()
        save_bundle(tr_err.model, out / "models" / "combined", {**tr_err.metadata, "metrics": tr_err.metrics})
        wall["train_error_s"] = time.perf_counter() - t0
        analytical_model = AnalyticalStepModel()
        hybrid_base = AnalyticalStepModel(
            dt_sim=p.hybrid_dt_sim
        )  # 4 RK4 steps per 0.02 s: 5x cheaper in NEMPC
        hybrid_model = None
        if p.hybrid:
            t0 = time.perf_counter()
            _stage(progress, 0.55, "training N_err on the analytical model (hybrid)")
            tr_h = train_error(
                ds_r,
                hybrid_base,
                preset=preset,
                seed=seed,
                device=device,
                progress=sub_callback(progress, 0.55, 0.60 if p.error_history > 1 else 0.62),
            )
            hybrid_model = tr_h.model.to(device).eval()
            save_bundle(tr_h.model, out / "models" / "hybrid", {**tr_h.metadata, "metrics": tr_h.metrics})
            wall["train_hybrid_s"] = time.perf_counter() - t0
        history_model = None
        if p.error_history > 1:
            t0 = time.perf_counter()
            lo = 0.60 if p.hybrid else 0.55
            _stage(progress, lo, f"training N_err with the last {p.error_history} states (variant)")
            tr_k = train_error(
                ds_r,
                sim_model,
                preset=preset,
                seed=seed,
                device=device,
                progress=sub_callback(progress, lo, 0.62),
                state_history=p.error_history,
            )
            history_model = tr_k.model.to(device).eval()
            save_bundle(
                tr_k.model, out / "models" / "combined_history", {**tr_k.metadata, "metrics": tr_k.metrics}
            )
            wall["train_error_history_s"] = time.perf_counter() - t0

        # 3. open-loop checks -------------------------------------------------------------------------
        t0 = time.perf_counter()
        _stage(progress, 0.62, "open-loop model checks")
        horizon_s = min(2.0, min(r.t[-1] for r in ev_r.runs) / 2)
        models_metrics: dict[str, Any] = {
            "surrogate_vs_analytical_angle_mae_2s": rollout_angle_mae(surrogate, ev_a.runs, horizon_s),
            "surrogate_vs_rig_angle_mae_2s": rollout_angle_mae(surrogate, ev_r.runs, horizon_s),
            "combined_vs_rig_angle_mae_2s": rollout_angle_mae(combined, ev_r.runs, horizon_s),
            "analytical_vs_rig_angle_mae_2s": rollout_angle_mae(analytical_model, ev_r.runs, horizon_s),
            "horizon_s": horizon_s,
            "surrogate_params": _model_size(surrogate),
            "combined_params": _model_size(combined),
            "surrogate_train": sim_metrics,
            "error_train": tr_err.metrics,
        }
        if hybrid_model is not None:
            models_metrics["hybrid_vs_rig_angle_mae_2s"] = rollout_angle_mae(
                hybrid_model, ev_r.runs, horizon_s
            )
        variant_models: dict[str, Any] = {"paper": combined, "no_guards": combined.with_guards(False)}
        if hybrid_model is not None:
            variant_models["hybrid"] = hybrid_model
        if history_model is not None:
            variant_models[f"history_{p.error_history}"] = history_model
        variants = _variants(variant_models, ev_r.runs, horizon_s)
        wall["model_checks_s"] = time.perf_counter() - t0

        # 4. closed loop ------------------------------------------------------------------------------
        models = {
            "surrogate": surrogate,
            "combined": combined,
            "hybrid": hybrid_model,
            "history": history_model,
        }
        ran, results, refs = run_experiments(
            models, spec_rig, p, seed, device, out, progress, span=(0.62, 0.99), only=experiments
        )
        for name, m in ran.items():
            wall[f"{name}_s"] = m["wall_s"]

        def improvement(a: str, b: str) -> dict[str, float]:
            if a not in ran or b not in ran:
                return {}
            ma, mb = ran[a], ran[b]
            keys = ("mean_error", "median_error", "std_error", "itae")
            return {k: 1.0 - mb[k] / ma[k] if ma[k] > 0 else float("nan") for k in keys}

        timing = {
            "surrogate_eval_ms": _eval_time_ms(surrogate, p.population, device),
            "combined_eval_ms": _eval_time_ms(combined, p.population, device),
            "population": p.population,
            "threads": torch.get_num_threads(),
            **wall,
            "total_s": time.perf_counter() - t_all,
        }
        result: dict[str, Any] = {
            "preset": preset,
            "seed": seed,
            "device": device,
            "rig": spec_rig,
            "meaningless": p.meaningless,
            "note": "smoke preset: tiny data, models and runs; the numbers mean nothing"
            if p.meaningless
            else "",
            "controller": _controller_config(p, seed).model_dump(mode="json"),
            "experiment_preset": p.model_dump(mode="json"),
            "references": {k: r.describe() for k, r in refs.items()},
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
            "models": models_metrics,
            "variants": variants,
            "timing": timing,
            "paper_table2": PAPER_TABLE2,
            "code_revision": code_revision(),
        }
        if hybrid_model is not None:
            result["improvement_hybrid"] = improvement("rig_surrogate", "rig_hybrid")
        (out / "results.json").write_text(json.dumps(result, indent=2, default=_json_default))
        (out / "table2.md").write_text(table2_markdown(result))
        if figures:
            _stage(progress, 0.99, "figures")
            from core.experiments.figures import write_figures

            write_figures(results, out / "figures")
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


def _json_default(o: object) -> object:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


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

        def fmt(v: float | None, d: int = 4) -> str:
            return "—" if v is None else f"{v:.{d}f}"

        lines.append(
            f"| {label} | {fmt(m['itae'])} | {fmt(pp.get('itae'))} | {fmt(m['mean_error'])} | "
            f"{fmt(pp.get('mean_error'))} | {fmt(m['median_error'])} | {fmt(pp.get('median_error'))} | "
            f"{fmt(m['std_error'])} | {fmt(m.get('step_time_ms_median'), 2)} | {fmt(pp.get('step_time_ms'), 1)} |"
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
        if key in ("rig_surrogate", "rig_combined", "rig_hybrid"):
            continue
        lines.append(
            f"| {key} | {m['mean_error']:.4f} | {m['median_error']:.4f} | {m['std_error']:.4f} | {m['itae']:.4f} |"
        )
    return "\n".join(lines) + "\n"
