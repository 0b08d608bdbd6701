"""Request and response bodies of the REST API, one module per resource.

Request bodies forbid unknown fields, bound every number and embed the typed specs of core as they are (the
experiment spec's plant, model and planner; the reference specs; training overrides validated by TrainConfig):
one definition serves the CLI, the API and the dashboard's forms. This package re-exports every body.
"""

from app.api.schemas.common import (
    ArtifactFile,
    Compare,
    CompareRow,
    IdPath,
    MetricSeries,
    Overrides,
    Page,
    Preset,
    RecordId,
    RecordMeta,
    RecordMetrics,
    RecordPatch,
    RecordPublic,
    Seed,
    Status,
    Strict,
    Tag,
    UTCDateTime,
)
from app.api.schemas.datasets import DatasetCreate, DatasetPublic
from app.api.schemas.experiments import (
    ExperimentControl,
    ExperimentControlState,
    ExperimentCreate,
    ExperimentPublic,
)
from app.api.schemas.jobs import MAX_SLEEP_POINTS, JobPublic, SleepJobCreate
from app.api.schemas.legacy import legacy_plant
from app.api.schemas.models import ModelCreate, ModelPublic
from app.api.schemas.pipelines import PipelineCreate, PipelinePublic, PlannerName
from app.api.schemas.scale import (
    BatchCreate,
    BatchLabel,
    BatchPublic,
    ScaleJob,
    SweepCreate,
    SweepPublic,
    SweepTrial,
)

__all__ = [
    "MAX_SLEEP_POINTS",
    "ArtifactFile",
    "BatchCreate",
    "BatchLabel",
    "BatchPublic",
    "Compare",
    "CompareRow",
    "DatasetCreate",
    "DatasetPublic",
    "ExperimentControl",
    "ExperimentControlState",
    "ExperimentCreate",
    "ExperimentPublic",
    "IdPath",
    "JobPublic",
    "MetricSeries",
    "ModelCreate",
    "ModelPublic",
    "Overrides",
    "Page",
    "PipelineCreate",
    "PipelinePublic",
    "PlannerName",
    "Preset",
    "RecordId",
    "RecordMeta",
    "RecordMetrics",
    "RecordPatch",
    "RecordPublic",
    "ScaleJob",
    "Seed",
    "SleepJobCreate",
    "Status",
    "Strict",
    "SweepCreate",
    "SweepPublic",
    "SweepTrial",
    "Tag",
    "UTCDateTime",
    "legacy_plant",
]
