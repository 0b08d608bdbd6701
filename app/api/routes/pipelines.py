"""Pipelines: list, get, label, delete (app.api.routes.records) and create: ``POST /pipelines`` (the whole
reproduce as a job)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response

from app.api.deps import DbDep, SupervisorDep
from app.api.routes.creating import create_record
from app.api.routes.records import PUBLIC, make_record_router
from app.api.schemas import PipelineCreate

router: APIRouter = make_record_router("pipeline")


@router.post("", status_code=202, response_model=PUBLIC["pipeline"], summary="Run the whole reproduce")
def create_pipeline(
    body: PipelineCreate, db: DbDep, sup: SupervisorDep, response: Response
) -> dict[str, Any]:
    params = body.model_dump(mode="json", exclude={"name", "tags", "notes", "plant"})
    # reproduce takes this plant in the rig's place (core.experiments.reproduce.rig_spec)
    params["plant"] = body.plant.model_dump(mode="json") if body.plant is not None else None
    return create_record(db, sup, response, "pipeline", body, params, body.seed, preset=body.preset)
