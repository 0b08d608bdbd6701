"""make_plant(spec): one entry point for every plant kind.

spec = {"plant": "analytical", "params": {JointParams fields}} (the fields may also be given flat),
       {"plant": "rig", "seed": N, **RigConfig fields},
       {"plant": "learned", "dlmpc_dir": DIR | "bundle": PATH, "sensing": bool, "seed": N},
       {"plant": "hardware", **HardwareConfig fields} (a robot over UDP or ROS 2, see core.hardware.plant).
"""

from __future__ import annotations

from typing import Any

from core.plants.base import Plant

PLANT_KINDS = ("analytical", "rig", "learned", "hardware")


def make_plant(spec: dict[str, Any]) -> Plant:
    """Build a plant from ``spec`` (see the module docstring). Raises ValueError naming a bad field."""
    spec = dict(spec)
    kind = spec.pop("plant", None)
    if kind == "analytical":
        from core.physics.params import JointParams
        from core.plants.analytical import AnalyticalPlant

        params = dict(spec.pop("params", {}))
        params.update(spec)
        return AnalyticalPlant(JointParams(**params))
    if kind == "rig":
        from core.plants.rig import RigConfig, RigPlant

        seed = int(spec.pop("seed", 0))
        return RigPlant(RigConfig(**spec), seed=seed)
    if kind == "learned":
        from core.plants.learned import LearnedPlant

        return LearnedPlant.from_spec(spec)
    if kind == "hardware":
        from core.hardware.plant import HardwarePlant

        return HardwarePlant(spec)
    raise ValueError(f"plant: unknown plant kind {kind!r} (one of {', '.join(PLANT_KINDS)})")
