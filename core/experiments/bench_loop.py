"""``softmpc bench loop``: the asynchronous real-time loop's actuation timing with a given planner and model.

The planner runs generations back to back on its thread; the actuation loop sends the plan's input for *now* at
every control tick against a plant stepping in wall-clock time (the virtual rig by default, on its one-run float
path, in a :class:`~core.hardware.realtime.WallClockPlant`). What is reported is measured on the wall clock at the plant's
boundary (docs/realtime.md), never from the planner's bookkeeping:

- ``jitter_*_ms``: tick → the command's send (``send_lag_s``);
- ``deadline_misses``: ticks whose command left later than ``tick + control_dt``; ``ticks_skipped``: ticks the
  loop could not serve at all;
- ``plan_age_*_ms``: tick → the arrival of the state the applied plan was computed from, and
  ``plan_age_p99_periods`` (the real-time Table 2 bar: ≤ 3);
- ``generation_*_ms`` and ``generations_per_s``: the planner's own step time and rate;
- ``mean_error``: the run's tracking error (rad), for a sense of the quality at this compute.
"""

from __future__ import annotations

import os
import platform
from typing import Any

import numpy as np
import torch

from core.control.planners import make_planner
from core.experiments.references import StepReference
from core.experiments.runner import run_closed_loop
from core.plants.analytical import AnalyticalPlantSpec
from core.plants.rig import RigPlant
from core.version import code_revision


def bench_async_loop(
    model: Any,
    planner_spec: Any,
    *,
    seconds: float = 5.0,
    plant: Any | None = None,
    seed: int = 0,
    device: str = "cpu",
    max_plan_age_s: float | None = None,
) -> dict[str, Any]:
    """Run the asynchronous loop for ``seconds`` (wall) and return its timing summary (module docstring).

    model: a batched one-step model; planner_spec: a planner spec (dict or config); plant: a plant (default: the
    analytical plant); max_plan_age_s: the stale-plan bound (default: the runner's)."""
    if not (0 < seconds <= 600):
        raise ValueError(f"seconds: {seconds!r} is not in (0, 600]")
    planner = make_planner(planner_spec, model, device)
    cfg = planner.config
    if plant is None or plant == "rig":
        plant = RigPlant(seed=seed)
    elif plant == "analytical":
        plant = AnalyticalPlantSpec().build()
    elif isinstance(plant, str):
        raise ValueError(f"plant: {plant!r} is not rig or analytical")
    ref = StepReference([[0.4, -0.3], [-0.3, 0.4], [0.2, 0.2]], hold_s=max(seconds / 3, 0.5))
    try:
        res = run_closed_loop(
            plant,
            planner,
            ref,
            duration_s=seconds,
            control_dt=float(cfg.control_dt),
            mode="realtime",
            planning="async",
            seed=seed,
            max_plan_age_s=max_plan_age_s,
            name="bench-loop",
        )
    finally:
        close = getattr(plant, "close", None)
        if callable(close):
            close()
    m = res.metrics
    gen = np.asarray(res.step_time_s, dtype=float)
    gens = float(m.get("planner_generations", 0.0))
    wall = float(res.meta.get("wall_s", seconds)) or seconds
    out: dict[str, Any] = {
        "planner": getattr(cfg, "planner", "nempc"),
        "plant": getattr(plant, "kind", type(plant).__name__),
        "control_dt_s": float(cfg.control_dt),
        "seconds": seconds,
        "rows": len(res.t),
        "control_ticks": m.get("control_ticks"),
        "ticks_skipped": m.get("ticks_skipped"),
        "deadline_misses": m.get("deadline_misses"),
        "safety_stop": res.meta.get("safety_stop"),
        "generations_per_s": gens / wall,
        "generation_median_ms": float(np.median(gen)) * 1e3 if len(gen) else None,
        "mean_error": m.get("mean_error"),
        "threads": torch.get_num_threads(),
        "cpu": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "torch": torch.__version__,
        "code_revision": code_revision(),
    }
    for key in ("jitter", "plan_age", "latency"):
        for stat in ("median", "p99", "max"):
            out[f"{key}_{stat}_ms"] = m.get(f"{key}_{stat}_ms")
    p99 = m.get("plan_age_p99_ms")
    out["plan_age_p99_periods"] = None if p99 is None else p99 / 1e3 / float(cfg.control_dt)
    out["plant_slip_s"] = (res.meta.get("wall_clock") or {}).get("slip_s")
    return out
