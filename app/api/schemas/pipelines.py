"""Bodies and answers of /pipelines (the whole reproduce)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictInt, field_validator, model_validator

from app.api.schemas.common import Preset, RecordMeta, RecordPublic, Seed
from app.api.schemas.legacy import legacy_plant
from core.control.config import Precision
from core.experiments.adapt import DEFAULT_STEPS
from core.experiments.references import MAX_TARGETS, Hold
from core.experiments.spec import BundleModelRef, HardwarePlantSpec, LearnedPlantSpec, RigPlantSpec
from core.learning.refit import RefitConfig
from core.plants.rig.drift import DriftConfig

PlannerName = Literal["nempc", "mppi", "cem", "ps"]


def _nempc_only() -> list[PlannerName]:
    return ["nempc"]


class AdaptSteps(BaseModel):
    """The adaptation runs' reference: ``n`` random steps held ``hold_s`` each, targets in ±``bound`` rad (the
    documented default: 60 × 2 s in ±0.8 rad); seeded with the pipeline's seed."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    n: StrictInt = Field(DEFAULT_STEPS["n"], ge=1, le=MAX_TARGETS)
    hold_s: Hold = DEFAULT_STEPS["hold_s"]
    bound: float = Field(DEFAULT_STEPS["bound"], gt=0, le=1.6, description="rad")


class PipelineAdapt(BaseModel):
    """The adaptation experiment instead of Table 2 (core.experiments.adapt, docs/learning.md): the combined
    model frozen, refit online and retrained offline on a drifting rig. Each part left out is the documented
    default (``DEFAULT_DRIFT``, ``DEFAULT_REFIT``, ``DEFAULT_STEPS``: 60 steps × 2 s)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    drift: DriftConfig | None = Field(
        None, description="How the rig drifts (default: the documented profile)"
    )
    refit: RefitConfig | None = Field(
        None,
        description="The online refit and its gate: RefitConfig fields, the others at its defaults, which are the "
        'documented DEFAULT_REFIT (e.g. {"swap_settled_s": 1.0}; default: DEFAULT_REFIT)',
    )
    steps: AdaptSteps | None = Field(None, description="The reference of the three runs")

    def kwargs(self) -> dict[str, Any]:
        """``reproduce(..., adapt=...)``'s keyword arguments (only the parts given)."""
        return {k: getattr(self, k).model_dump(mode="json") for k in ("drift", "refit", "steps")
                if getattr(self, k) is not None}  # fmt: skip


class PipelineCreate(RecordMeta):
    """The whole reproduce: data → N_sim → N_err → experiments → Table 2 (core.experiments.reproduce).

    ``plant`` is what stands for the rig (default: the virtual rig): rig options, another rig instance, a
    learned plant or a robot (its data collected from it, its experiments in real time)."""

    preset: Preset = "smoke"
    seed: Seed = 0
    plant: RigPlantSpec | LearnedPlantSpec | HardwarePlantSpec | None = Field(
        None, discriminator="plant", description="The plant standing for the rig (default: the virtual rig)"
    )
    seeds: list[Seed] | None = Field(
        None,
        min_length=1,
        max_length=32,
        description="Fan out: one reproduce per seed (× instance_seeds), aggregated with means and 95 % CIs; "
        "on Ray when the service's executor is ray",
    )
    instance_seeds: list[Seed | None] | None = Field(
        None,
        min_length=1,
        max_length=32,
        description="Fan out over rig instances (null = the default robot), × seeds",
    )
    planners: list[PlannerName] = Field(
        default_factory=_nempc_only,
        min_length=1,
        max_length=4,
        description="Also run Table 2's experiments with these planners at the preset's rollout budget",
    )
    mode: Literal["simulated", "realtime"] = Field(
        "simulated", description="Every experiment in simulated time or against plants on the wall clock"
    )
    planning: Literal["sync", "async"] = Field(
        "sync", description="realtime: sync or async (docs/realtime.md)"
    )
    delay_compensation: bool = Field(
        False,
        description="realtime, async: the planner plans from the state predicted at its plan's first tick "
        "(docs/realtime.md); false (default): from the measured state",
    )
    precision: Precision | None = Field(
        None,
        description="The planner's model precision in every experiment (null: the preset's, float32; bfloat16 is "
        "forced even where the CPU emulates it; auto: bfloat16 only where native and faster)",
    )
    adapt: PipelineAdapt | None = Field(
        None,
        description="Run the adaptation experiment instead (a drifting rig; the combined model frozen, refit "
        "online and retrained offline): true for the documented defaults, or the drift, refit and steps to use; "
        "writes adapt.json and adapt.md",
    )

    @field_validator("adapt", mode="before")
    @classmethod
    def _adapt_true(cls, value: Any) -> Any:
        return {} if value is True else value

    @model_validator(mode="before")
    @classmethod
    def _legacy(cls, data: Any) -> Any:
        if isinstance(data, dict) and data.get("rig") is not None and data.get("hardware") is not None:
            raise ValueError("hardware: give either rig overrides or a robot, not both")
        return legacy_plant(data, default=None)

    @model_validator(mode="after")
    def _one_rig(self) -> PipelineCreate:
        for name in ("seeds", "instance_seeds"):
            values = getattr(self, name)
            if values is not None and len(set(values)) != len(values):
                raise ValueError(f"{name}: must not repeat a value")
        if self.planning == "async" and self.mode != "realtime":
            raise ValueError("planning: async planning runs in real time (mode = realtime)")
        if self.delay_compensation and self.planning != "async":
            raise ValueError("delay_compensation: only with planning = async")
        if len(set(self.planners)) != len(self.planners):
            raise ValueError("planners: must not repeat a value")
        kind = self.plant.plant if self.plant is not None else "rig"
        if self.adapt is not None:
            if kind != "rig":
                raise ValueError(
                    f"adapt: the adaptation experiment drifts the virtual rig, not plant = {kind}"
                )
            if self.seeds or self.instance_seeds:
                raise ValueError(
                    "adapt: one adaptation experiment per pipeline (no seeds / instance_seeds fan-out)"
                )
            if self.planners != ["nempc"] or self.precision is not None:
                raise ValueError("adapt: the adaptation experiment runs the preset's NEMPC at its precision")
            rf = self.adapt.refit
            if (self.mode == "realtime" and rf is not None and "latency_s" in rf.model_fields_set
                    and rf.latency_s is not None):  # fmt: skip
                raise ValueError(
                    "adapt: refit.latency_s must be null in real time (answers taken on arrival)"
                )
            if isinstance(self.plant, RigPlantSpec) and self.plant.drift is not None:
                raise ValueError("adapt: give the drift as adapt.drift, not plant.drift")
        if kind != "rig" and (self.seeds or self.instance_seeds):
            raise ValueError(f"seeds: a fan-out runs on the virtual rig, not on plant = {kind}")
        if isinstance(self.plant, LearnedPlantSpec) and isinstance(self.plant.model, BundleModelRef):
            raise ValueError("plant.model.path: a request never names a server path")
        if (
            isinstance(self.plant, RigPlantSpec)
            and self.plant.instance_seed is not None
            and self.instance_seeds
        ):
            raise ValueError("instance_seeds: give the instances here or plant.instance_seed, not both")
        return self


class PipelinePublic(RecordPublic):
    preset: str
    children: dict[str, list[int]] = Field(default_factory=dict)
