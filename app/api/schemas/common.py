"""What every body and answer shares: strict models, record labels, the bounded id, seed, tag and time types,
lists in pages, files, metric series, Table 2 rows."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Generic, Literal, TypeVar

from fastapi import Path as PathParam
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, StrictInt, StringConstraints

from core.data.presets import PresetName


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
