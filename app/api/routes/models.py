"""Models: list, get, label, delete (app.api.routes.records) and create: ``POST /models`` (a training job)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response
from pydantic import ValidationError

from app.api.deps import DbDep, SupervisorDep
from app.api.errors import ApiError
from app.api.routes.creating import create_record
from app.api.routes.records import PUBLIC, make_record_router
from app.api.schemas import ModelCreate

router: APIRouter = make_record_router("model")


@router.post("", status_code=202, response_model=PUBLIC["model"], summary="Train a surrogate or error model")
def create_model(body: ModelCreate, db: DbDep, sup: SupervisorDep, response: Response) -> dict[str, Any]:
    if body.overrides:
        try:
            from core.learning.config import ERROR_PRESETS, SURROGATE_PRESETS, resolve_config

            presets = SURROGATE_PRESETS if body.kind == "surrogate" else ERROR_PRESETS
            resolve_config(body.preset, presets, body.overrides)
        except ValidationError as exc:
            err = exc.errors()[0]
            loc = ".".join(str(p) for p in err.get("loc", ()))
            raise ApiError(422, str(err.get("msg")), field=f"body.overrides.{loc}") from None
        except (TypeError, ValueError) as exc:
            raise ApiError(422, str(exc), field="body.overrides") from None
    params = body.model_dump(mode="json", exclude={"name", "tags", "notes"})
    return create_record(db, sup, response, "model", body, params, body.seed, kind=body.kind,
                   dataset_id=body.dataset_id, base_model_id=body.base_model_id)  # fmt: skip
