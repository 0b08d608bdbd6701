"""Datasets: list, get, label, delete (app.api.routes.records) and create: ``POST /datasets`` (a job)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response

from app.api.deps import DbDep, SupervisorDep
from app.api.routes.creating import create_record, preset_sizes, validate_signal
from app.api.routes.records import PUBLIC, make_record_router
from app.api.schemas import DatasetCreate

router: APIRouter = make_record_router("dataset")


@router.post("", status_code=202, response_model=PUBLIC["dataset"], summary="Generate a dataset (a job)")
def create_dataset(body: DatasetCreate, db: DbDep, sup: SupervisorDep, response: Response) -> dict[str, Any]:
    runs, duration = preset_sizes(body)
    params = {
        "plant": body.plant.model_dump(mode="json"),
        "runs": runs,
        "duration_s": duration,
        "seed": body.seed,
        "preset": body.preset,
        "signal": validate_signal(body.signal, duration),
    }
    return create_record(db, sup, response, "dataset", body, params, body.seed, plant=body.plant.plant, runs=runs,
                   duration_s=duration)  # fmt: skip
