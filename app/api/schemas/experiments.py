"""Bodies and answers of /experiments: the experiment spec (docs/spec.md) with a name, tags and notes."""

from __future__ import annotations

from typing import Any

from pydantic import model_validator

from app.api.schemas.common import RecordMeta, RecordPublic
from app.api.schemas.legacy import legacy_model, legacy_plant, no_server_paths
from core.experiments.spec import ExperimentSpec


class ExperimentCreate(RecordMeta, ExperimentSpec):
    """A closed-loop experiment: an :class:`~core.experiments.spec.ExperimentSpec` (plant, model, planner,
    reference, duration, mode, seed) with a name, tags and notes. Validated whole before anything is created;
    the record's ``params`` is the spec. Earlier bodies (``plant: "rig"`` + ``rig``, ``model_id``, ``nempc``)
    are still read. A model is a recorded one or the paper's networks, never a server path."""

    @model_validator(mode="before")
    @classmethod
    def _legacy(cls, data: Any) -> Any:
        data = legacy_plant(data)
        return legacy_model(data) if isinstance(data, dict) else data

    @model_validator(mode="after")
    def _paths(self) -> ExperimentCreate:
        no_server_paths(self)
        return self

    def spec(self) -> ExperimentSpec:
        """The experiment's spec (what the record stores as ``params``)."""
        return ExperimentSpec.model_validate(self.model_dump(exclude={"name", "tags", "notes"}))


class ExperimentPublic(RecordPublic):
    plant: str
    model_id: int | None
