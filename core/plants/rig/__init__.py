"""The virtual rig: a stand-in for the hardware with the reality gap of reality-gap.md, in layers L1–L5.

config (L1 draws and overrides) · valves (L2) · mechanics (L1 mismatch, L3, L4) · sensing (L5) · sim (batched
runs) · plant (RigPlant).
"""

from core.plants.rig.config import (
    DEFAULTS,
    INSTANCE_RANGES,
    LAYERS,
    RigConfig,
    RigParams,
    draw_instance,
    resolve,
)
from core.plants.rig.plant import RigPlant
from core.plants.rig.sim import RigRuns, RigSim, simulate_rig_runs

__all__ = [
    "DEFAULTS",
    "INSTANCE_RANGES",
    "LAYERS",
    "RigConfig",
    "RigParams",
    "RigPlant",
    "RigRuns",
    "RigSim",
    "draw_instance",
    "resolve",
    "simulate_rig_runs",
]
