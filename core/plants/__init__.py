"""Plants: everything that can be commanded with pressures and reports joint states."""

from core.plants.base import Plant, Sample
from core.plants.factory import PLANT_KINDS, make_plant

__all__ = ["PLANT_KINDS", "Plant", "Sample", "make_plant"]
