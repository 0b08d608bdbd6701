"""Bodies and answers of /sweeps and /experiment-batches (scale-out, docs/ray.md)."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, Field, StrictInt, StringConstraints, field_validator, model_validator

from app.api.schemas.common import Preset, RecordId, Seed, Status, Strict
from app.api.schemas.jobs import JobPublic
from app.api.schemas.legacy import legacy_model, legacy_plant
from core.control.planners import PlannerSpec
from core.experiments.references import RandomStepsSpec, ReferenceSpec
from core.experiments.spec import AnalyticalPlantSpec, BundleModelRef, ExperimentSpec, ModelRef, RigPlantSpec

#: A controller setting's label in an experiment batch (a table key).
BatchLabel = Annotated[str, StringConstraints(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.:+-]+$")]


def _default_robot() -> list[int | None]:
    return [None]


class SweepCreate(Strict):
    """A hyper-parameter search of the surrogate N_sim on Ray Tune (Optuna search, ASHA scheduler): every trial
    trains from the ``base`` preset and scores its validation rollout error (rad), subject to the measured NEMPC
    generation time at ``population`` not exceeding ``max_generation_ms``. Every trial becomes a child model
    record; the best one is tagged ``best``. Needs Ray (``pip install -e '.[ray]'``). The device is the
    service's (``SOFTMPC_DEVICE``)."""

    dataset_id: RecordId = Field(description="A succeeded dataset: the trials' training and validation runs")
    trials: StrictInt = Field(8, ge=1, le=256, description="Number of trials (Optuna samples)")
    concurrency: StrictInt = Field(2, ge=1, le=64, description="Trials running at the same time")
    seed: Seed = 0
    base: Preset = Field("smoke", description="The training preset every trial starts from")
    population: StrictInt = Field(
        1500, ge=8, le=200_000, description="NEMPC population the speed is measured at"
    )
    max_generation_ms: float = Field(
        10.0, gt=0, le=60_000, description="Largest NEMPC generation time a trial may need (ms)"
    )


class BatchCreate(Strict):
    """Closed-loop experiments over plant seeds × rig instances × planner settings, aggregated into one table
    (n, mean, std, 95 % CI of ITAE and mean error per setting and rig instance). Every experiment is the
    ``plant`` / ``model`` / ``planner`` / ``reference`` / ``duration_s`` spec with its seed, instance and
    setting. With ``SOFTMPC_EXECUTOR=ray`` every experiment is a Ray task; else they run one after another."""

    seeds: list[Seed] = Field(default_factory=lambda: [0], min_length=1, max_length=100)
    instance_seeds: list[Seed | None] = Field(
        default_factory=_default_robot,
        min_length=1,
        max_length=100,
        description="Rig instances (the rig's instance_seed); null: the default robot",
    )
    controllers: dict[BatchLabel, PlannerSpec] | None = Field(
        None,
        max_length=16,
        description="Named planner settings, {label: planner spec fields}; null: the default",
    )
    plant: AnalyticalPlantSpec | RigPlantSpec = Field(default_factory=RigPlantSpec, discriminator="plant")
    model: ModelRef | None = Field(None, description="The planner's model; null: the analytical model")
    reference: ReferenceSpec = Field(default_factory=RandomStepsSpec)
    duration_s: float | None = Field(None, gt=0, le=600, description="Default: the reference's length")

    @model_validator(mode="before")
    @classmethod
    def _legacy(cls, data: Any) -> Any:
        data = legacy_plant(data)
        if isinstance(data, dict) and "model_id" in data:
            data = legacy_model(data)
        return data

    @field_validator("seeds", "instance_seeds")
    @classmethod
    def _unique(cls, v: list[Any]) -> list[Any]:
        if len(set(v)) != len(v):
            raise ValueError("must not repeat a value")
        return v

    @model_validator(mode="after")
    def _grid(self) -> BatchCreate:
        if self.plant.plant != "rig" and self.instance_seeds != [None]:
            raise ValueError("instance_seeds: only with plant = rig")
        if isinstance(self.model, BundleModelRef):
            raise ValueError("model.path: a request never names a server path")
        n = len(self.seeds) * len(self.instance_seeds) * len(self.controllers or {"default": None})
        if n > 1000:
            raise ValueError(f"seeds: the grid has {n} experiments, at most 1000")
        return self

    def experiment(self) -> ExperimentSpec:
        """The spec every experiment of the batch starts from."""
        data: dict[str, Any] = {"plant": self.plant.model_dump(), "reference": self.reference.model_dump(),
                                "duration_s": self.duration_s}  # fmt: skip
        if self.model is not None:
            data["model"] = self.model.model_dump()
        return ExperimentSpec.model_validate(data)


class ScaleJob(BaseModel):
    """A sweep or an experiment batch: its job (``id`` is the job's id) and its summary when done."""

    id: int = Field(description="The job's id")
    job: JobPublic
    summary: dict[str, Any] = Field(
        default_factory=dict, description="sweep.json's / batch.json's summary (empty until the job is done)"
    )
    links: dict[str, str] = Field(default_factory=dict)


class SweepTrial(BaseModel):
    """One trial: its child model record."""

    model_id: int
    name: str
    status: Status
    best: bool = Field(description="The trial registered as the sweep's best (tag 'best')")
    objective: float | None = Field(None, description="Validation rollout error (rad; +1000 if too slow)")
    params: dict[str, Any] = Field(description="Its hyper-parameters")
    metrics: dict[str, Any]
    error: str | None
    links: dict[str, str] = Field(default_factory=dict)


class SweepPublic(ScaleJob):
    best_model_id: int | None = None
    hyper_parameters: list[str] = Field(default_factory=list, description="The searched parameters")
    trials: list[SweepTrial] = Field(default_factory=list, description="Sorted by objective, best first")


class BatchPublic(ScaleJob):
    rows: list[dict[str, Any]] = Field(default_factory=list, description="One per experiment")
    table: list[dict[str, Any]] = Field(
        default_factory=list,
        description="Per (label, instance_seed): runs and {n, mean, std, ci95} per metric",
    )
