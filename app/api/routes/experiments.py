"""Experiments: list, get, label, delete (app.api.routes.records) and create: ``POST /experiments`` with an
experiment spec (docs/spec.md), validated whole before 202."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response

from app.api.deps import DbDep, SettingsDep, SupervisorDep
from app.api.routes.creating import check_model, check_planner_dt, create_record, model_dt
from app.api.routes.records import PUBLIC, make_record_router
from app.api.schemas import ExperimentCreate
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
