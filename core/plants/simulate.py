"""Open-loop simulation: the one implementation behind ``softmpc simulate`` and ``POST /api/v1/simulate``."""

from __future__ import annotations

from typing import Any

import numpy as np

from core.plants.base import Plant
from core.plants.registry import PlantContext
from core.state import STATE_NAMES, STATE_UNITS


def make_simulation_plant(
    plant: str,
    params: dict[str, Any],
    dt: float,
    seed: int,
    *,
    bundle: str | None = None,
    context: PlantContext | None = None,
) -> Plant:
    """The plant for an open-loop simulation at output step ``dt`` (s), through the one plant factory.

    ``params`` are the kind's spec fields: JointParams fields for ``analytical`` (its RK4 step becomes the
    largest ≤ 1 ms that divides ``dt``), RigConfig fields for ``rig``, and for ``learned`` a bundle (``bundle``,
    or ``{"bundle": PATH}`` / ``{"dlmpc_dir": DIR}``). ``dt`` must be a whole multiple of the plant's step.
    Raises ``ValueError`` (or pydantic's ``ValidationError``, a subclass) naming the problem. ``seed`` seeds the
    plant at its reset; ``context``: where a learned plant's model references resolve (the paper's networks).
    """
    from core.plants.registry import make_plant, validate_plant_spec

    spec_data: dict[str, Any] = {"plant": plant, **params}
    path = bundle or params.get("bundle") or params.get("dlmpc_dir")
    if path is not None:
        spec_data = {"plant": plant, "model": {"kind": "bundle", "path": str(path)}}
    spec = validate_plant_spec(spec_data)
    fit = getattr(spec, "for_output_step", None)
    if callable(fit):
        spec = fit(dt)
    pl = make_plant(spec, context)
    ratio = dt / pl.dt
    if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
        pl.close()
        raise ValueError(f"dt: must be a whole multiple of the {plant} plant's step ({pl.dt:g} s)")
    return pl


def simulate_open_loop(
    plant: Plant, x0: np.ndarray, commands: np.ndarray, dt: float, *, seed: int = 0, truth: bool = False
) -> dict[str, Any]:
    """Hold ``commands[i]`` (steps, 4) kPa for ``dt`` s each from ``x0`` (8,).

    Returns ``{"t": (steps+1,), "x": (steps+1, 8), "state_names", "units"}`` as lists, x0 first; ``x`` is what
    the sensors report unless ``truth`` (and the plant has a ground truth). Closes the plant.
    """
    try:
        plant.reset(x0, seed=seed)
        use_truth = truth and plant.ground_truth() is not None
        xs = [[float(v) for v in x0]]
        ts = [0.0]
        for i in range(len(commands)):
            s = plant.step(commands[i], dt)
            x = plant.ground_truth() if use_truth else s.x
            xs.append([float(v) for v in np.asarray(x)])
            ts.append(round((i + 1) * dt, 12))
    finally:
        plant.close()
    return {"t": ts, "x": xs, "state_names": list(STATE_NAMES), "units": list(STATE_UNITS)}
