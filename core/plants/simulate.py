"""Open-loop simulation: the one implementation behind ``softmpc simulate`` and ``POST /api/v1/simulate``."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from core.plants.base import Plant
from core.state import STATE_NAMES, STATE_UNITS


def make_simulation_plant(
    plant: str, params: dict[str, Any], dt: float, seed: int, *, bundle: str | None = None
) -> Plant:
    """The plant for an open-loop simulation at output step ``dt`` (s).

    analytical: RK4 at the largest step ≤ 1 ms that divides ``dt``; rig: ``dt`` must be a multiple of its
    simulation step; learned: ``params`` is ``{"dlmpc_dir": DIR}`` or ``{"bundle": PATH}`` (or ``bundle``),
    and ``dt`` must equal the model's step. Raises ``ValueError`` (or pydantic's ``ValidationError``, a
    subclass) naming the problem.
    """
    if plant == "analytical":
        from core.physics.params import JointParams
        from core.plants.analytical import AnalyticalPlant

        n_sub = max(1, math.ceil(dt / 1e-3 - 1e-9))
        return AnalyticalPlant(JointParams(**params), dt=dt / n_sub, record=False)
    if plant == "rig":
        from core.plants.rig import RigConfig, RigPlant

        cfg = RigConfig(**params)
        ratio = dt / cfg.dt_sim
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(f"dt: must be a multiple of the rig's simulation step ({cfg.dt_sim:g} s)")
        return RigPlant(cfg, seed=seed)
    if plant == "learned":
        from core.plants.learned import LearnedPlant

        spec = {**params, "seed": seed}
        if bundle is not None:
            spec["bundle"] = bundle
        pl = LearnedPlant.from_spec(spec)
        if abs(pl.dt - dt) > 1e-9:
            raise ValueError(f"dt: must equal the learned model's step ({pl.dt:g} s)")
        return pl
    raise ValueError(f"plant: unknown plant {plant!r} (analytical, rig or learned)")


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
