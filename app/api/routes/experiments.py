"""Experiments: list, get, label, delete (app.api.routes.records) and create: ``POST /experiments`` with an
experiment spec (docs/spec.md), validated whole before 202."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response

from app.api.deps import DbDep, SupervisorDep
from app.api.routes.creating import check_model, create_record
from app.api.routes.records import PUBLIC, make_record_router
from app.api.schemas import ExperimentCreate
from core.learning.loader import RecordModelRef

router: APIRouter = make_record_router("experiment")


@router.post(
    "",
    status_code=202,
    response_model=PUBLIC["experiment"],
    summary="Run an experiment (a planner in closed loop)",
)
def create_experiment(
    body: ExperimentCreate, db: DbDep, sup: SupervisorDep, response: Response
) -> dict[str, Any]:
    spec = body.spec()
    params = spec.model_dump(mode="json")
    model_id = spec.model.id if isinstance(spec.model, RecordModelRef) else None
    plant_model = getattr(spec.plant, "model", None)
    if isinstance(plant_model, RecordModelRef):
        with db.read() as session:
            check_model(session, plant_model.id, "body.plant.model.id")
    return create_record(db, sup, response, "experiment", body, params, spec.seed, plant=spec.plant.plant,
                   model_id=model_id, ref_fields={"model_id": "body.model.id"})  # fmt: skip
