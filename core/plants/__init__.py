"""Plants: everything that can be commanded with pressures and reports joint states."""

from core.plants.base import Plant, Sample

__all__ = ["Plant", "Sample"]
