"""Experiments: list, get, label, delete (app.api.routes.records) and create: ``POST /experiments`` with an
experiment spec (docs/spec.md), validated whole before 202."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from pydantic import BaseModel, Field

from app.api.deps import DbDep, SettingsDep, SupervisorDep
from app.api.errors import ApiError
from app.api.routes.creating import check_model, check_planner_dt, create_record, model_dt
from app.api.routes.records import PUBLIC, make_record_router
from app.api.schemas import ExperimentControl, ExperimentControlState, ExperimentCreate, IdPath
from app.db.models import Dataset, Experiment
from app.jobs.control import read_state, send_request
from core.learning.loader import RecordModelRef
from core.state import DT_MODEL

router: APIRouter = make_record_router("experiment")


@router.post(
    "",
    status_code=202,
    response_model=PUBLIC["experiment"],
    summary="Run an experiment (a planner in closed loop)",
)
def create_experiment(
    body: ExperimentCreate, db: DbDep, sup: SupervisorDep, settings: SettingsDep, response: Response
) -> dict[str, Any]:
    spec = body.spec()
    params = body.params()
    model_id = spec.model.id if isinstance(spec.model, RecordModelRef) else None
    plant_model = getattr(spec.plant, "model", None)
    with db.read() as session:
        if isinstance(plant_model, RecordModelRef):
            check_model(session, plant_model.id, "body.plant.model.id")
        if model_id is not None:  # a model record's step is in its bundle: the planner must step with it
            rec = check_model(session, model_id, "body.model.id")
            check_planner_dt(spec.planner.dt, model_dt(settings, rec), f"model {model_id}")
        else:  # the paper's networks and the analytical model step at 0.02 s
            check_planner_dt(spec.planner.dt, DT_MODEL, f"the {spec.model.kind} model")
        if body.adapt is not None:
            check_adaptable(session, spec, rec if model_id is not None else None)
    return create_record(db, sup, response, "experiment", body, params, spec.seed, plant=spec.plant.plant,
                   model_id=model_id, ref_fields={"model_id": "body.model.id"})  # fmt: skip


def check_adaptable(session: Any, spec: Any, rec: Any) -> None:
    """``adapt`` needs a combined model record (N_sim + N_err) with its training dataset (the refit's replay and
    the gate's original validation set): else a 422 naming ``body.adapt``."""
    if rec is None:
        raise ApiError(422, f"online refit needs a combined model record (model.kind = record), not the "
                       f"{spec.model.kind} model", field="body.adapt")  # fmt: skip
    if rec.kind != "combined":
        raise ApiError(422, f"online refit needs a combined model (N_sim + N_err); model {rec.id} is a "
                       f"{rec.kind} model", field="body.adapt")  # fmt: skip
    ds = session.get(Dataset, rec.dataset_id) if rec.dataset_id is not None else None
    if ds is None or ds.status != "succeeded" or not ds.artifact_dir:
        raise ApiError(422, f"online refit replays and gates on model {rec.id}'s training dataset, which is not "
                       "recorded (or not succeeded)", field="body.adapt")  # fmt: skip


def _running_dir(db: Any, settings: Any, record_id: int) -> Path:
    """The artifact directory of running experiment ``record_id`` (404 unknown, 409 not running)."""
    with db.read() as session:
        rec = session.get(Experiment, record_id)
        if rec is None:
            raise ApiError(404, f"experiment {record_id} not found")
        if rec.status != "running":
            raise ApiError(409, f"experiment {record_id} is {rec.status}, not running: nothing to change")
    return Path(settings.artifacts_dir) / "experiments" / str(record_id)


@router.post(
    "/{record_id}/control",
    response_model=ExperimentControlState,
    summary="Change a running experiment: planner settings, the planner, the model, pause, pace",
    responses={409: {"description": "The experiment is not running"}},
)
def control_experiment(
    record_id: IdPath, body: ExperimentControl, db: DbDep, settings: SettingsDep
) -> dict[str, Any]:
    """The change takes effect between two controller steps (docs/live-view.md); the answer is the state after it
    was accepted. A refused change (a field out of its bounds, a fixed field, a model of another step) is a 422
    naming ``body.<field>`` and changes nothing."""
    art = _running_dir(db, settings, record_id)
    reply = send_request(art, body.request(), timeout_s=15.0)
    if reply is None:
        raise ApiError(409, f"experiment {record_id} did not answer (starting or finishing): try again")
    if not reply.get("ok"):
        raise ApiError(422, str(reply.get("error", "refused")), field=f"body.{reply.get('field', 'planner')}")
    return {"running": True, **reply["state"]}


@router.get(
    "/{record_id}/control",
    response_model=ExperimentControlState,
    summary="What a running experiment runs with",
)
def experiment_control_state(record_id: IdPath, db: DbDep, settings: SettingsDep) -> dict[str, Any]:
    art = _running_dir(db, settings, record_id)
    state = read_state(art)
    return {"running": True} if state is None else {**state, "running": True}


class LiveRow(BaseModel):
    """One live frame as the experiment page plots it (app.live.receiver.plot_row); null where not reported."""

    seq: int = Field(
        description="The frame's number in this stream, from 1 (ask for newer ones with ?since=)"
    )
    t: float | None = Field(None, description="Run time, s")
    cost: float | None = Field(None, description="The applied plan's predicted cost (the planner's best)")
    u: list[float | None] = Field(default_factory=list, description="Commanded inputs p1..p4, kPa")
    step_time_ms: float | None = Field(None, description="Controller compute time of the step, ms")
    plan_age_ms: float | None = Field(None, description="Age of the applied plan, ms")
    control_dt_ms: float | None = Field(None, description="The control period, ms")
    deadline_misses: int | None = Field(None, description="Deadline misses of the run so far")


class LiveFrames(BaseModel):
    """The newest live frames of an experiment, from its worker's stream (docs/live-view.md)."""

    experiment_id: int
    status: str = Field(description="The experiment record's status")
    live: bool = Field(description="Whether this service runs the live view (frames are received at all)")
    state: str = Field(
        description="The stream: none (no frame yet), running, stale (silent 10 s), or how it ended "
        "(finished, cancelled, failed)"
    )
    seq: int = Field(0, description="The newest frame's seq (pass it as ?since= next time)")
    rows: list[LiveRow] = Field(default_factory=list, description="Frames with seq > since, oldest first")


@router.get(
    "/{record_id}/live",
    response_model=LiveFrames,
    summary="A running experiment's newest live frames (cost, inputs, planner timing)",
)
def experiment_live(
    record_id: IdPath,
    request: Request,
    db: DbDep,
    since: Annotated[int, Query(ge=0, le=10**12, description="Only frames with a larger seq")] = 0,
) -> dict[str, Any]:
    """The frames the service received from the experiment's worker (the same stream the 3D view draws), kept
    for the last :data:`app.live.receiver.PLOT_ROWS` frames (≈20 s at 60 frames/s). 404 for an unknown
    experiment; a finished one answers its stream's end state while the service still remembers it."""
    with db.read() as session:
        rec = session.get(Experiment, record_id)
        if rec is None:
            raise ApiError(404, f"experiment {record_id} not found")
        status = str(rec.status)
    live = getattr(request.app.state, "live", None)
    receiver = getattr(live, "receiver", None)
    out: dict[str, Any] = {"experiment_id": record_id, "status": status, "live": receiver is not None}
    if receiver is None:
        return {**out, "state": "none"}
    state, seq, rows = receiver.plot_rows(str(record_id), since)
    return {**out, "state": state, "seq": seq, "rows": rows}
