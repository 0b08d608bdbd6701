"""One experiment specification: what to control (plant), with which model, by which planner, towards what.

An :class:`ExperimentSpec` is the whole description of one closed-loop experiment, validated once, the same from
every origin (REST, CLI, Python, batches, sweeps, reproduce), and recorded as it is: two records with equal
settings have equal specs. :func:`core.experiments.run.run_experiment` runs one.

- ``plant``: a :data:`PlantSpec`, keyed by ``plant``: ``analytical`` (:class:`AnalyticalPlantSpec`), ``rig``
  (:class:`RigPlantSpec`: the virtual rig's RigConfig fields), ``learned`` (:class:`LearnedPlantSpec`: a learned
  model as the plant) or ``hardware`` (:class:`HardwarePlantSpec`: a robot over UDP or ROS 2);
- ``model``: a :data:`ModelRef`, keyed by ``kind``: ``record`` (by id), ``bundle`` (a path; not over REST),
  ``paper`` (the paper's networks) or ``analytical``;
- ``planner``: a :data:`PlannerSpec`, keyed by ``planner`` (``nempc`` today);
- ``reference``, ``duration_s`` (default: the reference's length), ``mode`` (``simulated`` or ``realtime``;
  a robot always runs in real time), ``planning`` (real time: ``sync`` or ``async``, docs/realtime.md),
  ``preview`` and ``seed`` (the plant's draws; the planner has its own).

Importing this module registers every plant kind (the learned plant and the robot register themselves).
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from core.control.planners import PlannerSpec
from core.experiments.references import RandomStepsSpec, ReferenceSpec, make_reference
from core.hardware.spec import HardwarePlantSpec
from core.learning.loader import (
    AnalyticalModelRef,
    BundleModelRef,
    ModelRef,
    PaperModelRef,
    RecordModelRef,
)
from core.learning.plant import LearnedPlantSpec
from core.plants import AnalyticalPlantSpec, RigPlantSpec
from core.plants.registry import PlantContext, make_plant

#: The longest experiment one spec may describe (s), whatever gives its length.
MAX_DURATION_S = 3600.0

#: Every plant kind's spec, keyed by ``plant``.
PlantSpec = Annotated[
    AnalyticalPlantSpec | RigPlantSpec | LearnedPlantSpec | HardwarePlantSpec, Field(discriminator="plant")
]

__all__ = [
    "MAX_DURATION_S",
    "AnalyticalModelRef",
    "AnalyticalPlantSpec",
    "BundleModelRef",
    "ExperimentSpec",
    "HardwarePlantSpec",
    "LearnedPlantSpec",
    "ModelRef",
    "PaperModelRef",
    "PlannerSpec",
    "PlantContext",
    "PlantSpec",
    "RecordModelRef",
    "RigPlantSpec",
    "build_plant",
    "model_refs",
]


def _default_planner() -> Any:
    from core.control.config import NEMPCConfig

    return NEMPCConfig()


class ExperimentSpec(BaseModel):
    """One closed-loop experiment (module docstring). Units: s; the planner's in its own config."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    plant: PlantSpec = Field(default_factory=RigPlantSpec, description="What is controlled")
    model: ModelRef = Field(default_factory=AnalyticalModelRef, description="The planner's model")
    planner: PlannerSpec = Field(default_factory=_default_planner, description="The planner")
    reference: ReferenceSpec = Field(default_factory=RandomStepsSpec, description="The target angles")
    duration_s: float | None = Field(
        None, gt=0, le=MAX_DURATION_S, description="Seconds (default: the reference's length)"
    )
    mode: Literal["simulated", "realtime"] | None = Field(
        None,
        description="simulated: compute is free, reproducible; realtime: the plant runs on the wall clock "
        "(default: realtime for a robot, else simulated)",
    )
    planning: Literal["sync", "async"] = Field(
        "sync",
        description="realtime only: sync (the paper: one planner step per control tick) or async (the planner "
        "runs back to back on the newest state and the actuation loop applies its plan for now: docs/realtime.md)",
    )
    max_plan_age_s: float | None = Field(
        None, gt=0, le=10, description="async: stop safely when the newest plan is older than this (s)"
    )
    delay_compensation: bool = Field(
        False,
        description="async: the planner plans from the state its model predicts at the tick its plan is first "
        "applied, not from the measured one (docs/realtime.md)",
    )
    plant_process: bool = Field(
        False,
        description="realtime, a simulated plant: step it in its own process (no interpreter lock shared with "
        "the planner) instead of on a thread of the experiment's",
    )
    preview: bool = Field(False, description="Give the planner the reference along its horizon")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="Seed of the plant's random draws")

    @model_validator(mode="after")
    def _check(self) -> ExperimentSpec:
        if self.mode is None:
            object.__setattr__(self, "mode", "realtime" if self.plant.plant == "hardware" else "simulated")
        if self.plant.plant == "hardware" and self.mode != "realtime":
            raise ValueError("mode: a robot (plant = hardware) runs in real time")
        if self.planning == "async" and self.mode != "realtime":
            raise ValueError("planning: async planning runs in real time (mode = realtime)")
        if self.max_plan_age_s is not None and self.planning != "async":
            raise ValueError("max_plan_age_s: only with planning = async")
        if self.delay_compensation and self.planning != "async":
            raise ValueError("delay_compensation: only with planning = async")
        if self.plant_process and (self.mode != "realtime" or self.plant.plant == "hardware"):
            raise ValueError("plant_process: a simulated plant in real time (mode = realtime) only")
        if self.duration_s is None:
            length = float(make_reference(self.reference).duration)
            if not math.isfinite(length) or length > MAX_DURATION_S:
                raise ValueError(
                    f"duration_s: the reference lasts {length:g} s, more than {MAX_DURATION_S:g} s: "
                    "give a shorter reference or duration_s"
                )
        return self

    @property
    def duration(self) -> float:
        """The run's length (s): ``duration_s`` or the reference's."""
        if self.duration_s is not None:
            return float(self.duration_s)
        return float(make_reference(self.reference).duration)

    def label(self) -> str:
        """``<planner> + <model> on <plant>``, for people."""
        from core.learning.loader import describe_model_ref

        return f"{self.planner.planner.upper()} + {describe_model_ref(self.model)} on {self.plant.plant}"


def build_plant(spec: Any, context: PlantContext | None = None) -> Any:
    """The plant of a :data:`PlantSpec` (or of its dict): :func:`core.plants.registry.make_plant`."""
    return make_plant(spec, context)


def model_refs(spec: BaseModel) -> list[Any]:
    """Every :data:`ModelRef` inside ``spec`` (the planner's model and a learned plant's), to check they exist."""
    out: list[Any] = []
    if isinstance(spec, ExperimentSpec):
        out.append(spec.model)
        if isinstance(spec.plant, LearnedPlantSpec):
            out.append(spec.plant.model)
    return out
