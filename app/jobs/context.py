"""What a job kind sees: :class:`JobContext` (its parameters, where to write, how to report) and
:class:`JobCancelled`. The worker (:mod:`app.jobs.worker`) makes the context; the kinds (:mod:`app.jobs.kinds`)
use it; neither imports the other's internals."""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from app.db.engine import Database
from core.plants.registry import PlantContext
from core.progress import ProgressEvent


class Reporter(Protocol):
    """The worker's reporter: progress, metric points and flushes, batched into the database."""

    def progress(self, ev: ProgressEvent) -> None: ...

    def metric(self, record_type: str, record_id: int, name: str, step: float, value: float) -> None: ...

    def flush(self) -> None: ...


class JobCancelled(Exception):
    """Raised inside the job when a cancel (SIGTERM from the supervisor) arrives."""


@dataclass
class JobContext:
    """What a job kind sees: its parameters, where to write, and how to report.

    ``artifact_dir`` (created) is ``<data_dir>/artifacts/<type>s/<record id>`` (``jobs/<job id>`` without a
    record). ``progress`` is a :data:`core.progress.ProgressCallback` that also raises :class:`JobCancelled`
    once a cancel has arrived. ``metric(name, step, value)`` adds a point to the record's metric series.
    """

    job_id: int
    attempt: int
    kind: str
    params: dict[str, Any]
    record_type: str | None
    record_id: int | None
    data_dir: Path
    artifact_dir: Path
    device: str
    db: Database
    log: logging.Logger
    _reporter: Reporter
    cancelled: threading.Event = field(default_factory=threading.Event)
    #: The kind stops by itself when ``cancelled`` is set (saving what it has) instead of being interrupted.
    soft_cancel: bool = False
    #: "local" or "ray": where the kind's fan-out work runs (app/jobs/ray_executor.py).
    executor: str = "local"
    ray_address: str | None = None

    def progress(self, ev: ProgressEvent) -> None:
        if self.cancelled.is_set() and not self.soft_cancel:
            raise JobCancelled("cancelled")
        self._reporter.progress(ev)

    def metric(self, name: str, step: float, value: float) -> None:
        """A point of series ``name`` of this job's record (of the job itself, type "job", without one)."""
        if self.record_type is not None and self.record_id is not None:
            owner = (self.record_type, self.record_id)
        else:
            owner = ("job", self.job_id)
        self._reporter.metric(*owner, name, float(step), float(value))

    def metrics(self, name: str, points: list[tuple[float, float]]) -> None:
        for step, value in points:
            self.metric(name, step, value)

    def flush(self) -> None:
        self._reporter.flush()

    def relative(self, path: Path) -> str:
        """``path`` relative to the data directory (how records store artifact locations)."""
        return str(path.resolve().relative_to(self.data_dir))

    def record_dir(self, record_type: str, record_id: int) -> Path:
        """The artifact directory of a succeeded record (``ValueError`` naming ``<type>_id`` otherwise)."""
        from sqlalchemy import select

        from app.db.models import RECORD_CLASSES

        cls = RECORD_CLASSES[record_type]
        with self.db.read() as s:
            rec = s.scalars(select(cls).where(cls.id == record_id)).first()
            if rec is None or rec.status != "succeeded" or not rec.artifact_dir:
                raise ValueError(
                    f"{record_type}_id: {record_type} {record_id} is not a succeeded {record_type}"
                )
            return (self.data_dir / rec.artifact_dir).resolve()

    def plant_context(self) -> PlantContext:
        """Where a spec's references resolve in this service: record ids here, the paper's networks and the
        e-stop registry from the settings (never from a request)."""
        from app.settings import get_settings

        settings = get_settings()
        return PlantContext(
            resolve_record=lambda model_id: self.record_dir("model", model_id),
            paper_dir=settings.paper_dir,
            estop_registry_dir=None,  # core.hardware.estop's default: <data dir>/hardware, the service's
            event_log=self.artifact_dir / "safety_events.jsonl",
        )
