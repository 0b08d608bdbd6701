"""Request and response bodies of the REST API.

Request bodies forbid unknown fields, bound every number and reuse the typed configs of core (NEMPCConfig,
the reference specs, TrainConfig overrides, RigConfig): one definition serves the CLI, the API and the GUI.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Generic, Literal, TypeVar

from fastapi import Path as PathParam
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    StrictInt,
    StringConstraints,
    field_validator,
    model_validator,
)

from core.control.planners import PlannerSpec
from core.data.presets import PresetName
from core.experiments.references import RandomStepsSpec, ReferenceSpec
from core.experiments.spec import (
    AnalyticalPlantSpec,
    BundleModelRef,
    ExperimentSpec,
    HardwarePlantSpec,
    LearnedPlantSpec,
    ModelRef,
    RigPlantSpec,
)


def _as_utc(d: datetime) -> datetime:
    return d if d.tzinfo is not None else d.replace(tzinfo=UTC)


#: Times are stored naive in UTC; the API sends them with their offset (RFC 3339).
UTCDateTime = Annotated[datetime, AfterValidator(_as_utc)]
Status = Literal["queued", "running", "succeeded", "failed", "cancelled", "lost"]
Preset = PresetName  # one name list: core.data.presets
Tag = Annotated[str, StringConstraints(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.:+-]+$")]
Seed = Annotated[StrictInt, Field(ge=0, le=2**31 - 1, description="Seed of every random draw, recorded")]
RecordId = Annotated[int, Field(ge=1, le=2**53)]
#: A record or job id in a URL path.
IdPath = Annotated[int, PathParam(ge=1, le=2**53, description="Record or job id")]
#: A free-form JSON object of overrides, validated by the core config it overrides (size-limited here).
Overrides = Annotated[dict[str, Any], Field(max_length=64)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class RecordMeta(Strict):
    name: str = Field("", max_length=200, description="A label for people")
    tags: list[Tag] = Field(default_factory=list, max_length=32)
    notes: str = Field("", max_length=10_000)


class RecordPatch(Strict):
    """What may change on a record after creation: labels, never parameters."""

    name: str | None = Field(None, max_length=200)
    tags: list[Tag] | None = Field(None, max_length=32)
    notes: str | None = Field(None, max_length=10_000)


# ----------------------------------------------------------------------------------------------- creates
def legacy_plant(data: Any, default: str | None = "rig") -> Any:
    """Earlier bodies named the plant ``plant: "rig"`` with ``rig`` / ``hardware`` options beside it; map them
    onto the plant spec (``plant: {"plant": "rig", ...}``) so scripts keep working. A plant spec passes."""
    if not isinstance(data, dict):
        return data
    data = dict(data)
    plant = data.get("plant", default)
    rig, hardware = data.pop("rig", None), data.pop("hardware", None)
    if isinstance(plant, str) or plant is None:
        if plant is None and hardware is not None:
            plant = "hardware"
        if plant is None and rig is not None:
            plant = "rig"
        if plant is None:
            return data
        if hardware is not None and plant != "hardware":
            raise ValueError("hardware: only with plant = hardware")
        if rig is not None and plant != "rig":
            raise ValueError("rig: only with plant = rig")
        if plant == "hardware" and hardware is None:
            raise ValueError("hardware: required for plant = hardware (the robot's transport and safety)")
        extra = hardware if plant == "hardware" else rig
        if extra is not None and not isinstance(extra, dict):
            raise ValueError(f"{'hardware' if plant == 'hardware' else 'rig'}: must be an object")
        data["plant"] = {"plant": plant, **(extra or {})}
    elif rig is not None or hardware is not None:
        raise ValueError("rig: give the plant spec in 'plant' only")
    return data


def _legacy_model(data: dict[str, Any]) -> dict[str, Any]:
    """``model_id: N`` (earlier bodies) is ``model: {"kind": "record", "id": N}``; ``nempc`` is ``planner``."""
    if "model_id" in data:
        model_id = data.pop("model_id")
        if model_id is not None:
            if data.get("model") is not None:
                raise ValueError("model_id: give model or model_id, not both")
            data["model"] = {"kind": "record", "id": model_id}
    if "nempc" in data:
        nempc = data.pop("nempc")
        if data.get("planner") is not None:
            raise ValueError("nempc: give planner or nempc, not both")
        if nempc is not None:
            data["planner"] = {"planner": "nempc", **nempc} if isinstance(nempc, dict) else nempc
    if data.get("model") is None:
        data.pop("model", None)
    if data.get("planner") is None:
        data.pop("planner", None)
    return data


def _no_server_paths(spec: ExperimentSpec) -> None:
    for ref, where in ((spec.model, "model"),) + (
        ((spec.plant.model, "plant.model"),) if isinstance(spec.plant, LearnedPlantSpec) else ()
    ):
        if isinstance(ref, BundleModelRef):
            raise ValueError(
                f"{where}.path: a request never names a server path: give a recorded model "
                '({"kind": "record", "id": N}) or the paper\'s networks ({"kind": "paper"})'
            )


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


class ModelCreate(RecordMeta):
    """Train a surrogate N_sim (``kind = surrogate``, Algorithm 1), an error model N_err on top of a recorded
    surrogate (``kind = combined``: N_sim + N_err, Algorithm 2; ``error`` is read as ``combined``) or on top of
    the analytical model (``kind = hybrid``, beyond the paper)."""

    kind: Literal["surrogate", "combined", "hybrid"]
    dataset_id: RecordId
    base_model_id: RecordId | None = Field(None, description="The surrogate under N_err (kind = error)")
    preset: Preset = "smoke"
    overrides: Overrides | None = Field(None, description="Training settings to override (validated)")
    seed: Seed = 0

    @model_validator(mode="before")
    @classmethod
    def _legacy_kind(cls, data: Any) -> Any:
        if isinstance(data, dict) and data.get("kind") == "error":  # the earlier name of the combined model
            data = {**data, "kind": "combined"}
        return data

    @model_validator(mode="after")
    def _base(self) -> ModelCreate:
        if self.kind == "combined" and self.base_model_id is None:
            raise ValueError("base_model_id: required for kind = combined")
        if self.kind != "combined" and self.base_model_id is not None:
            raise ValueError("base_model_id: only for kind = combined")
        return self


class ExperimentCreate(RecordMeta, ExperimentSpec):
    """A closed-loop experiment: an :class:`~core.experiments.spec.ExperimentSpec` (plant, model, planner,
    reference, duration, mode, seed) with a name, tags and notes. Validated whole before anything is created;
    the record's ``params`` is the spec. Earlier bodies (``plant: "rig"`` + ``rig``, ``model_id``, ``nempc``)
    are still read. A model is a recorded one or the paper's networks, never a server path."""

    @model_validator(mode="before")
    @classmethod
    def _legacy(cls, data: Any) -> Any:
        data = legacy_plant(data)
        return _legacy_model(data) if isinstance(data, dict) else data

    @model_validator(mode="after")
    def _paths(self) -> ExperimentCreate:
        _no_server_paths(self)
        return self

    def spec(self) -> ExperimentSpec:
        """The experiment's spec (what the record stores as ``params``)."""
        return ExperimentSpec.model_validate(self.model_dump(exclude={"name", "tags", "notes"}))


PlannerName = Literal["nempc", "mppi", "cem", "ps"]


def _nempc_only() -> list[PlannerName]:
    return ["nempc"]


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
        if len(set(self.planners)) != len(self.planners):
            raise ValueError("planners: must not repeat a value")
        kind = self.plant.plant if self.plant is not None else "rig"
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


class SleepJobCreate(Strict):
    """The diagnostic job kind: sleeps in steps, reports progress, writes metric points; no science."""

    kind: Literal["sleep"] = "sleep"
    seconds: float = Field(1.0, gt=0, le=600)
    steps: StrictInt = Field(10, ge=1, le=10_000)
    metrics_per_step: StrictInt = Field(1, ge=0, le=1000)
    fail_at_step: StrictInt | None = Field(None, ge=0, le=10_000)

    @model_validator(mode="after")
    def _points(self) -> SleepJobCreate:
        if self.steps * self.metrics_per_step > MAX_SLEEP_POINTS:
            raise ValueError(f"metrics_per_step: steps × metrics_per_step must be at most {MAX_SLEEP_POINTS}")
        return self


#: The most metric points one sleep job may write.
MAX_SLEEP_POINTS = 100_000


# ----------------------------------------------------------------------------------------------- outputs
class RecordPublic(BaseModel):
    id: int
    type: str
    name: str
    status: Status
    params: dict[str, Any]
    metrics: dict[str, Any]
    tags: list[str]
    notes: str
    created_at: UTCDateTime
    started_at: UTCDateTime | None
    finished_at: UTCDateTime | None
    seed: int | None
    software_version: str
    code_revision: str
    origin: str
    error: str | None
    job_id: int | None
    pipeline_id: int | None = None
    artifact_dir: str | None = Field(
        None,
        description="Where the files are: relative to the data directory (absolute for a CLI run elsewhere)",
    )
    links: dict[str, str] = Field(default_factory=dict)


class DatasetPublic(RecordPublic):
    plant: str
    runs: int | None
    duration_s: float | None
    content_hash: str | None


class ModelPublic(RecordPublic):
    kind: str
    dataset_id: int | None
    base_model_id: int | None


class ExperimentPublic(RecordPublic):
    plant: str
    model_id: int | None


class PipelinePublic(RecordPublic):
    preset: str
    children: dict[str, list[int]] = Field(default_factory=dict)


class JobPublic(BaseModel):
    id: int
    kind: str
    status: Status
    params: dict[str, Any]
    record_type: str | None
    record_id: int | None
    attempt: int
    pid: int | None
    heartbeat_at: UTCDateTime | None
    progress: float
    message: str
    eta_s: float | None
    error: str | None
    exit_code: int | None
    cancel_requested: bool
    created_at: UTCDateTime
    started_at: UTCDateTime | None
    finished_at: UTCDateTime | None
    links: dict[str, str] = Field(default_factory=dict)


T = TypeVar("T")


class Page(BaseModel, Generic[T]):
    items: list[T]
    total: int
    limit: int
    offset: int


class ArtifactFile(BaseModel):
    name: str = Field(description="Path relative to the record's artifact directory")
    size: int
    url: str


class MetricSeries(BaseModel):
    name: str
    step: list[float]
    value: list[float]


class RecordMetrics(BaseModel):
    id: int
    type: str
    metrics: dict[str, Any]
    series: list[MetricSeries]


class CompareRow(BaseModel):
    """One row of Table 2 (Johnson et al. 2021): ITAE, mean and median tracking error, execution time."""

    experiment_id: int
    name: str
    model: str
    itae: float | None = Field(None, description="rad·s² (paper's unit label: rad² s)")
    mean_error: float | None = Field(None, description="rad")
    median_error: float | None = Field(None, description="rad")
    execution_time_s: float | None = Field(None, description="Median controller step time (s)")


class Compare(BaseModel):
    columns: list[str]
    rows: list[CompareRow]


# ------------------------------------------------------------------------------- scale-out (docs/ray.md)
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
            data = _legacy_model(data)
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
