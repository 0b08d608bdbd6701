"""``run_experiment``: the one closed-loop assembly. Every caller uses it: the REST job, the CLI, batches, sweeps
and ``reproduce``.

From an :class:`~core.experiments.spec.ExperimentSpec` it builds the plant (the one factory), loads the model
(the one loader) unless the caller hands it one already in memory, builds the planner (fusing the paper's network
pairs where the planner config asks, on ``device``) and runs :func:`core.experiments.runner.run_closed_loop`. The
result's ``meta["spec"]`` is the spec as it ran, ``meta["device"]`` the device.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any

from core.control.planners import make_planner
from core.experiments.control import RunControl
from core.experiments.references import make_reference
from core.experiments.runner import ExperimentResult, run_closed_loop
from core.experiments.spec import ExperimentSpec, build_plant
from core.learning.loader import load_model
from core.plants.registry import PlantContext
from core.progress import ProgressCallback


def load_spec_model(spec: ExperimentSpec, context: PlantContext | None = None, device: str = "cpu") -> Any:
    """The planner's model of ``spec`` (record ids and the paper's networks resolve through ``context``)."""
    ctx = context or PlantContext()
    return load_model(spec.model, device=device, resolve_record=ctx.resolve_record, paper_dir=ctx.paper_dir)


def run_experiment(
    spec: ExperimentSpec,
    *,
    on_frame: Callable[[dict[str, Any]], None] | None = None,
    progress: ProgressCallback | None = None,
    should_stop: threading.Event | None = None,
    device: str = "cpu",
    context: PlantContext | None = None,
    model: Any | None = None,
    name: str = "experiment",
    control: RunControl | None = None,
) -> ExperimentResult:
    """Run the experiment ``spec`` describes and return its time series and metrics.

    on_frame: live frames (see :func:`run_closed_loop`); progress: progress events; should_stop: set it to end
    the run early (the steps done are kept); context: where record ids, the paper's networks and a robot's
    e-stop registry resolve (the service's settings); model: an already loaded model standing for
    ``spec.model`` (reproduce hands over the models it just trained and saved); control: a
    :class:`~core.experiments.control.RunControl` through which planner settings, the planner, the model, pause
    and pace change while the run lasts (recorded per row and in ``meta["events"]``).
    """
    plant = build_plant(spec.plant, context)
    try:
        net = model if model is not None else load_spec_model(spec, context, device)
        cfg = spec.planner
        control_dt = float(cfg.control_dt)
        if plant.dt > control_dt + 1e-12:  # e.g. a learned plant steps at 0.02 s: control at a multiple of it
            control_dt = math.ceil(plant.dt / control_dt - 1e-9) * control_dt
            cfg = type(cfg).model_validate({**cfg.model_dump(), "control_dt": control_dt})
        planner: Any = make_planner(cfg, net, device)
        if control is not None:
            planner = control.wrap(planner, model=net, device=device)
        result = run_closed_loop(
            plant,
            planner,
            make_reference(spec.reference),
            duration_s=spec.duration_s,
            control_dt=control_dt,
            mode=spec.mode or "simulated",
            planning=spec.planning,
            max_plan_age_s=spec.max_plan_age_s,
            plant_process=spec.plant_process,
            delay_compensation=spec.delay_compensation,
            on_frame=on_frame,
            progress=progress,
            preview=spec.preview,
            seed=spec.seed,
            name=name,
            stop=should_stop,
            control=control,
        )
    finally:
        plant.close()
    result.meta["spec"] = spec.model_dump(mode="json")
    result.meta["device"] = device
    return result
