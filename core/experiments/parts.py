"""The parts of a reproduce that its variants share (:mod:`core.experiments.reproduce`,
:mod:`core.experiments.adapt`, :mod:`core.experiments.planner_figures`): the plant standing for the rig, datasets
from any plant spec, where models are saved, one closed-loop experiment of a preset, and a planner comparable with
a preset's NEMPC. Nothing here imports those modules, so they import each other in no circle."""

from __future__ import annotations

from typing import Any

import numpy as np

from core.control import NEMPCConfig
from core.data.format import Dataset, Run
from core.experiments.presets import Preset
from core.experiments.references import ReferenceSpec
from core.experiments.runner import ExperimentResult
from core.plants.base import Plant
from core.plants.registry import PlantContext
from core.progress import ProgressCallback, ProgressEvent
from core.version import code_revision


def rig_spec(rig: dict[str, Any] | None) -> dict[str, Any]:
    """The plant spec that stands for the rig: ``{"plant": "rig", **overrides}`` or a given plant spec (a learned
    plant, a robot), validated (:data:`core.experiments.spec.PlantSpec`) and returned as JSON."""
    from pydantic import TypeAdapter

    from core.experiments.spec import PlantSpec

    rig = dict(rig or {})
    if "plant" not in rig:
        rig = {"plant": "rig", **rig}
    typed: Any = TypeAdapter(PlantSpec).validate_python(rig)
    out: dict[str, Any] = typed.model_dump(mode="json")
    return out


def build_plant(spec: dict[str, Any], context: PlantContext | None = None) -> Plant:
    """The plant of a plant spec (:func:`core.experiments.spec.build_plant`, the one factory)."""
    from core.experiments.spec import build_plant as build

    plant: Plant = build(spec, context)
    return plant


def make_dataset(
    spec: dict[str, Any],
    runs: int,
    duration_s: float,
    seed: int,
    progress: ProgressCallback | None = None,
    context: PlantContext | None = None,
) -> Dataset:
    """Runs from any plant spec: :func:`core.data.generate.generate_dataset` for the analytical model and the
    rig; for other plants (the learned plant) the rig's default command signal, held per plant step, logged on
    the plant's own grid with measured and true states; a robot's are collected (its spec's ``collect_runs``)."""
    from core.data.generate import DEFAULT_SIGNALS, generate_dataset, run_seeds
    from core.plants.registry import validate_plant_spec
    from core.signals import make_signal

    typed: Any = validate_plant_spec(spec)
    if callable(getattr(typed, "simulate_runs", None)):  # the analytical model, the rig: batched
        return generate_dataset(typed, runs, duration_s, seed, progress=progress)
    if callable(getattr(typed, "collect_runs", None)):  # a robot: square waves, its timestamps, 1 ms grid
        collected: Dataset = typed.collect_runs(runs, duration_s, seed, progress=progress, context=context)
        return collected

    plant = build_plant(spec, context)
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


#: Where reproduce saves each model (under ``out/models``).
MODEL_DIRS = {
    "surrogate": "surrogate",
    "combined": "combined",
    "hybrid": "hybrid",
    "history": "combined_history",
}


def _controller_config(p: Preset, seed: int) -> NEMPCConfig:
    return p.planner_for(seed)


def _experiment(
    name: str,
    plant_spec: dict[str, Any],
    model: Any,
    reference: ReferenceSpec,
    p: Preset,
    seed: int,
    device: str,
    *,
    preview: bool = False,
    progress: ProgressCallback | None = None,
    model_ref: dict[str, Any] | None = None,
    context: PlantContext | None = None,
    planner: Any | None = None,
    loop: dict[str, Any] | None = None,
) -> ExperimentResult:
    """One closed-loop experiment of the preset (:func:`core.experiments.run.run_experiment`); ``model`` is the
    model already in memory, ``model_ref`` where it is saved (recorded in the spec); ``planner``: another planner
    config than the preset's NEMPC; ``loop``: ``{"mode", "planning"}`` (default: simulated time)."""
    from core.experiments.run import run_experiment
    from core.experiments.spec import ExperimentSpec

    spec = ExperimentSpec.model_validate(
        {
            "plant": plant_spec,
            "model": model_ref or {"kind": "analytical"},
            "planner": (planner if planner is not None else _controller_config(p, seed)).model_dump(),
            "reference": reference.model_dump(),
            "preview": preview,
            "seed": seed,
            **(loop or {}),
        }
    )
    return run_experiment(spec, model=model, device=device, progress=progress, name=name, context=context)


def comparable_planner(kind: str, p: Preset, seed: int) -> Any:
    """Planner ``kind`` with the preset planner's horizon, knots, rates, cost and bounds, sized to the same rollout
    budget (sequences rolled out per step) as the preset's NEMPC population."""
    from core.control.planners import planner_config_classes, with_budget

    classes = planner_config_classes()
    if kind not in classes:
        raise ValueError(f"planners: unknown planner {kind!r} (one of {', '.join(classes)})")
    cls = classes[kind]
    shared = {k: v for k, v in p.planner_for(seed).model_dump().items() if k in cls.model_fields}
    shared.pop("planner", None)
    shared.pop("population", None)
    return with_budget(cls.model_validate({**shared, "planner": kind}), p.population)


def json_default(o: object) -> object:
    """``json.dumps``'s fallback for what results hold: numpy arrays and scalars as lists and numbers, else str."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)
