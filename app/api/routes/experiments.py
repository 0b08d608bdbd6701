"""Experiments: list, get, label, delete (app.api.routes.records) and create: ``POST /experiments`` with an
experiment spec (docs/spec.md), validated whole before 202."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import APIRouter, Response

from app.api.deps import DbDep, SettingsDep, SupervisorDep
from app.api.errors import ApiError
from app.api.routes.creating import check_model, check_planner_dt, create_record, model_dt
from app.api.routes.records import PUBLIC, make_record_router
from app.api.schemas import ExperimentControl, ExperimentControlState, ExperimentCreate, IdPath
from app.db.models import Experiment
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
    params = spec.model_dump(mode="json")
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
    return create_record(db, sup, response, "experiment", body, params, spec.seed, plant=spec.plant.plant,
                   model_id=model_id, ref_fields={"model_id": "body.model.id"})  # fmt: skip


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
