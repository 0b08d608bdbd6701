"""Plants: everything that can be commanded with pressures and reports joint states.

The analytical model and the virtual rig register here; the learned plant (``core.learning.plant``) and a robot
(``core.hardware.spec``) register where they are defined (see :mod:`core.plants.registry`).
"""

from core.plants.analytical import AnalyticalPlantSpec
from core.plants.base import Plant, Sample
from core.plants.registry import PlantContext, make_plant, plant_kinds, register_plant, validate_plant_spec
from core.plants.rig.plant import RigPlantSpec

register_plant("analytical", AnalyticalPlantSpec, lambda spec, _ctx: spec.build())
register_plant("rig", RigPlantSpec, lambda spec, _ctx: spec.build())

__all__ = [
    "AnalyticalPlantSpec",
    "Plant",
    "PlantContext",
    "RigPlantSpec",
    "Sample",
    "make_plant",
    "plant_kinds",
    "register_plant",
    "validate_plant_spec",
]
