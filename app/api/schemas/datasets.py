"""Bodies and answers of /datasets."""

from __future__ import annotations

from typing import Any

from pydantic import Field, StrictInt, model_validator

from app.api.schemas.common import Overrides, Preset, RecordMeta, RecordPublic, Seed
from app.api.schemas.legacy import legacy_plant
from core.experiments.spec import AnalyticalPlantSpec, HardwarePlantSpec, RigPlantSpec


class DatasetCreate(RecordMeta):
    """A dataset of open-loop runs on a plant spec: the analytical model, the virtual rig (batched simulation) or a
    real robot (``{"plant": "hardware", ...}``: the paper's bounded random square-wave commands sent over UDP or
    ROS 2 through the safety layer, recorded with the robot's own timestamps and resampled to the 1 ms grid).

    ``runs`` and ``duration_s`` may be left out when ``preset`` gives them (core.data.presets; a robot takes the
    rig's sizes). Earlier bodies' ``plant: "rig"`` with ``rig`` / ``hardware`` options are still read.
    """

    plant: AnalyticalPlantSpec | RigPlantSpec | HardwarePlantSpec = Field(discriminator="plant")
    runs: StrictInt | None = Field(None, ge=1, le=1000)
    duration_s: float | None = Field(None, gt=0, le=3600, description="Length of each run (s)")
    seed: Seed = 0
    preset: Preset | None = None
    signal: Overrides | None = Field(None, description="Excitation signal spec (core.signals)")

    @model_validator(mode="before")
    @classmethod
    def _legacy(cls, data: Any) -> Any:
        return legacy_plant(data, default=None)

    @model_validator(mode="after")
    def _sizes(self) -> DatasetCreate:
        if self.preset is None:
            if self.runs is None:
                raise ValueError("runs: required unless preset is given")
            if self.duration_s is None:
                raise ValueError("duration_s: required unless preset is given")
        if self.runs is not None and self.duration_s is not None and self.runs * self.duration_s > 36_000:
            raise ValueError("runs: runs × duration_s must be at most 36000 s")
        return self


class DatasetPublic(RecordPublic):
    plant: str
    runs: int | None
    duration_s: float | None
    content_hash: str | None
