"""Bodies and answers of /experiments: the experiment spec (docs/spec.md) with a name, tags and notes."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictInt, StringConstraints, model_validator

from app.api.schemas.common import RecordMeta, RecordPublic
from app.api.schemas.legacy import legacy_model, legacy_plant, no_server_paths
from core.experiments.spec import ExperimentSpec
from core.learning.refit import RefitConfig
from core.state import DT_MODEL


class ExperimentCreate(RecordMeta, ExperimentSpec):
    """A closed-loop experiment: an :class:`~core.experiments.spec.ExperimentSpec` (plant, model, planner,
    reference, duration, mode, seed) with a name, tags and notes. Validated whole before anything is created;
    the record's ``params`` is the spec. Earlier bodies (``plant: "rig"`` + ``rig``, ``model_id``, ``nempc``)
    are still read. A model is a recorded one or the paper's networks, never a server path.

    ``adapt`` (beyond the paper, docs/learning.md): refit the model's N_err online while the run lasts — only for a
    model record of kind ``combined`` (the service checks it) — stored in the record's ``params`` beside the
    spec."""

    adapt: RefitConfig | None = Field(
        None,
        description="Online refit of N_err while the experiment runs (a combined model record only): refits in "
        "a worker process, a validation gate, accepted candidates hot-swapped and recorded as model records",
    )

    @model_validator(mode="before")
    @classmethod
    def _legacy(cls, data: Any) -> Any:
        data = legacy_plant(data)
        return legacy_model(data) if isinstance(data, dict) else data

    @model_validator(mode="after")
    def _paths(self) -> ExperimentCreate:
        no_server_paths(self)
        if self.adapt is not None:
            realtime = self.mode == "realtime" or self.plant.plant == "hardware"
            if realtime and self.adapt.latency_s is not None:
                raise ValueError(
                    "adapt.latency_s: a real-time run takes a refit when it arrives (null); it cannot wait"
                )
            ratio = DT_MODEL / float(self.planner.control_dt)
            if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
                raise ValueError(
                    f"adapt: the refit needs a control period dividing the model step {DT_MODEL} s "
                    f"(planner.control_dt is {self.planner.control_dt} s)"
                )
        return self

    def spec(self) -> ExperimentSpec:
        """The experiment's spec (what the record stores as ``params``, with ``adapt`` when given)."""
        return ExperimentSpec.model_validate(self.model_dump(exclude={"name", "tags", "notes", "adapt"}))

    def params(self) -> dict[str, Any]:
        """The record's ``params``: the spec, and ``adapt`` when given."""
        out: dict[str, Any] = self.spec().model_dump(mode="json")
        if self.adapt is not None:
            out["adapt"] = self.adapt.model_dump(mode="json")
        return out


class ExperimentPublic(RecordPublic):
    plant: str
    model_id: int | None


#: A planner field's value in a live change: a number, a flag, a name, a short list of numbers, or null.
PlannerValue = (
    StrictBool
    | StrictInt
    | float
    | Annotated[str, StringConstraints(max_length=64)]
    | None
    | Annotated[list[float], Field(max_length=64)]
)


class ExperimentControl(BaseModel):
    """A change to a running experiment (docs/live-view.md): taken between two controller steps and recorded in
    its time series (``settings_version``, ``model_version``, ``planner``) and its ``events``."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    planner: (
        Annotated[dict[Annotated[str, StringConstraints(max_length=64)], PlannerValue], Field(max_length=64)]
        | None
    ) = Field(
        None,
        description='Planner spec fields to change (e.g. {"q": [...]} or {"planner": "mppi"}); horizon, dt '
        "and control_dt stay fixed while the run lasts",
    )
    paused: StrictBool | None = Field(None, description="Pause (true) or resume (false) a simulated run")
    realtime_factor: float | None = Field(
        None, gt=0, le=1000, description="Pace a simulated run: plant seconds per wall second"
    )
    model_id: StrictInt | None = Field(
        None, ge=1, le=2**53, description="A finished model record to hot-swap in"
    )
    clear_realtime_factor: StrictBool = Field(
        False, description="Run a simulated experiment as fast as it computes"
    )

    @model_validator(mode="after")
    def _something(self) -> ExperimentControl:
        if not self.model_fields_set - {"clear_realtime_factor"} and not self.clear_realtime_factor:
            raise ValueError("give at least one of planner, paused, realtime_factor, model_id")
        return self

    def request(self) -> dict[str, Any]:
        """The control channel's request (app.jobs.control)."""
        out: dict[str, Any] = {"source": "api"}
        for key in ("planner", "paused", "model_id"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        if self.realtime_factor is not None or self.clear_realtime_factor:
            out["realtime_factor"] = self.realtime_factor
        return out


class ExperimentControlState(BaseModel):
    """What a running experiment runs with now."""

    running: bool
    planner: dict[str, Any] | None = None
    settings_version: int = Field(0, description="The settings the newest step ran with")
    model_version: int = 0
    requested_settings_version: int = Field(
        0, description="The newest accepted change (from the next step on)"
    )
    requested_model_version: int = 0
    paused: bool = False
    realtime_factor: float | None = None
    events: list[dict[str, Any]] = Field(default_factory=list)
