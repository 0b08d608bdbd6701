"""The records: datasets, models (bundles), experiments (closed-loop runs), pipelines (reproduce runs), jobs.

Every record carries its status, parameters (immutable once started), summary metrics, tags and notes, times,
artifact location, seed and software version. Time series stay in files under the data directory; summary
metrics live in ``metrics`` and metric series (training loss per epoch, tracking error over time) in
:class:`MetricPoint` rows for plots and comparisons.

All times are naive UTC. ``artifact_dir`` is relative to the data directory for records the service made
(absolute for a CLI run that wrote elsewhere); it is resolved and confined to the data directory before use.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, ClassVar

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    event,
    inspect,
)
from sqlalchemy.orm import Mapped, Session, declared_attr, mapped_column

from app.db.base import Base, utcnow

#: Status of a job and of the record it produces.
STATUSES = ("queued", "running", "succeeded", "failed", "cancelled", "lost")
TERMINAL = frozenset({"succeeded", "failed", "cancelled", "lost"})
ACTIVE = frozenset({"queued", "running"})
#: Record types, as used in URLs (plural), job kinds and ``MetricPoint.record_type``.
RECORD_TYPES = ("dataset", "model", "experiment", "pipeline")


class RecordMixin:
    """Columns shared by every record type."""

    record_type: ClassVar[str]

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), default="")
    status: Mapped[str] = mapped_column(String(16), default="queued", index=True)
    params: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    metrics: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    tags: Mapped[list[str]] = mapped_column(JSON, default=list)
    notes: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, index=True)
    started_at: Mapped[datetime | None] = mapped_column(DateTime)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime)
    artifact_dir: Mapped[str | None] = mapped_column(String(1000))
    seed: Mapped[int | None] = mapped_column(Integer)
    software_version: Mapped[str] = mapped_column(String(40), default="")
    code_revision: Mapped[str] = mapped_column(String(80), default="")
    #: "api" (made by a job of the service) or "cli" (a command recorded its run).
    origin: Mapped[str] = mapped_column(String(8), default="api")
    error: Mapped[str | None] = mapped_column(Text)

    @declared_attr
    def job_id(cls) -> Mapped[int | None]:
        return mapped_column(ForeignKey("jobs.id", ondelete="SET NULL"), index=True)


class Job(Base):
    """One unit of supervised work, run by one spawned worker process per attempt.

    ``attempt`` is the fencing number: a worker writes only while the row still says ``running`` with its
    attempt, so a worker the supervisor gave up on cannot overwrite a later state.
    """

    __tablename__ = "jobs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    kind: Mapped[str] = mapped_column(String(32), index=True)
    status: Mapped[str] = mapped_column(String(16), default="queued", index=True)
    params: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    record_type: Mapped[str | None] = mapped_column(String(16))
    record_id: Mapped[int | None] = mapped_column(Integer)
    attempt: Mapped[int] = mapped_column(Integer, default=0)
    pid: Mapped[int | None] = mapped_column(Integer)
    heartbeat_at: Mapped[datetime | None] = mapped_column(DateTime)
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    message: Mapped[str] = mapped_column(String(500), default="")
    eta_s: Mapped[float | None] = mapped_column(Float)
    error: Mapped[str | None] = mapped_column(Text)
    exit_code: Mapped[int | None] = mapped_column(Integer)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow, index=True)
    started_at: Mapped[datetime | None] = mapped_column(DateTime)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime)
    log_path: Mapped[str | None] = mapped_column(String(1000))


class JobEvent(Base):
    """What ``GET /jobs/{id}/events`` streams: ``type`` is progress, log or status; ``id`` is the SSE id."""

    __tablename__ = "job_events"
    __table_args__ = (Index("ix_job_events_job_id_id", "job_id", "id"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"))
    attempt: Mapped[int] = mapped_column(Integer, default=0)
    type: Mapped[str] = mapped_column(String(16))
    data: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class MetricPoint(Base):
    """One point of a metric series of a record: ``step`` is the x value (epoch, or time in s)."""

    __tablename__ = "metric_points"
    __table_args__ = (Index("ix_metric_points_record", "record_type", "record_id", "name", "step"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    record_type: Mapped[str] = mapped_column(String(16))
    record_id: Mapped[int] = mapped_column(Integer)
    name: Mapped[str] = mapped_column(String(64))
    step: Mapped[float] = mapped_column(Float)
    value: Mapped[float] = mapped_column(Float)


class Pipeline(RecordMixin, Base):
    """A reproduce run; its datasets, models and experiments link back through ``pipeline_id``."""

    __tablename__ = "pipelines"
    record_type = "pipeline"

    preset: Mapped[str] = mapped_column(String(16), default="")


class ChildMixin:
    @declared_attr
    def pipeline_id(cls) -> Mapped[int | None]:
        return mapped_column(ForeignKey("pipelines.id", ondelete="SET NULL"), index=True)


class Dataset(RecordMixin, ChildMixin, Base):
    __tablename__ = "datasets"
    record_type = "dataset"

    plant: Mapped[str] = mapped_column(String(16), default="")
    runs: Mapped[int | None] = mapped_column(Integer)
    duration_s: Mapped[float | None] = mapped_column(Float)
    content_hash: Mapped[str | None] = mapped_column(String(64))


class Model(RecordMixin, ChildMixin, Base):
    """A model bundle: ``kind`` is "surrogate" (N_sim), "combined" (N_sim + N_err) or "hybrid" (analytical +
    N_err)."""

    __tablename__ = "models"
    record_type = "model"

    kind: Mapped[str] = mapped_column(String(16), default="surrogate")
    dataset_id: Mapped[int | None] = mapped_column(ForeignKey("datasets.id", ondelete="SET NULL"))
    base_model_id: Mapped[int | None] = mapped_column(ForeignKey("models.id", ondelete="SET NULL"))


class Experiment(RecordMixin, ChildMixin, Base):
    """A closed-loop run: ``plant`` it ran on, ``model_id`` the controller's model (None: analytical)."""

    __tablename__ = "experiments"
    record_type = "experiment"

    plant: Mapped[str] = mapped_column(String(16), default="")
    model_id: Mapped[int | None] = mapped_column(ForeignKey("models.id", ondelete="SET NULL"))


#: Record type → model class (typed loosely: the four share RecordMixin's columns).
RECORD_CLASSES: dict[str, type[Any]] = {
    "dataset": Dataset,
    "model": Model,
    "experiment": Experiment,
    "pipeline": Pipeline,
}


class ImmutableParamsError(ValueError):
    """Raised when the parameters of a record or job that has started are changed."""


@event.listens_for(Session, "before_flush")
def _params_immutable_once_started(session: Session, _ctx: object, _instances: object) -> None:
    # Parameters are what a result was computed from: once work started they are history, not settings.
    for obj in session.dirty:
        if not isinstance(obj, RecordMixin | Job):
            continue
        state = inspect(obj)
        hist = state.attrs.params.history
        if not hist.has_changes():
            continue
        status_hist = state.attrs.status.history
        before = status_hist.deleted[0] if status_hist.deleted else obj.status
        if before != "queued":
            raise ImmutableParamsError(
                f"{type(obj).__name__} {obj.id}: parameters are immutable once started"
            )
