"""POST routes that create records: each answers 202 with the record (with its ``job_id``) and a Location."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response
from pydantic import ValidationError

from app.api.deps import DbDep, SupervisorDep
from app.api.errors import ApiError
from app.api.routes.records import API, PUBLIC, get_record, make_record_router, to_public
from app.api.schemas import (
    DatasetCreate,
    ExperimentCreate,
    ModelCreate,
    PipelineCreate,
    RecordMeta,
)
from app.db.base import utcnow
from app.db.models import RECORD_CLASSES
from app.jobs import store
from core.learning.loader import RecordModelRef
from core.version import __version__, code_revision


def _validate_signal(spec: dict[str, Any] | None, duration_s: float) -> dict[str, Any] | None:
    """Check a signal spec by building it (core.signals raises SignalError naming what is wrong)."""
    if spec is None:
        return None
    from core.signals import make_signal

    try:
        make_signal(spec, min(duration_s, 1.0), 0)
    except Exception as exc:  # whatever building the signal rejects is the client's input
        raise ApiError(422, f"invalid signal spec: {exc}"[:500], field="body.signal") from None
    return spec


def _create(
    db: DbDep,
    sup: SupervisorDep,
    response: Response,
    record_type: str,
    meta: RecordMeta,
    params: dict[str, Any],
    seed: int | None,
    ref_fields: dict[str, str] | None = None,
    **fields: Any,
) -> dict[str, Any]:
    cls = RECORD_CLASSES[record_type]
    names = ref_fields or {}
    with db.write() as session:
        for ref_field, ref_type in (
            ("dataset_id", "dataset"),
            ("base_model_id", "model"),
            ("model_id", "model"),
        ):
            ref = fields.get(ref_field)
            if ref is not None:
                try:
                    referenced = get_record(session, ref_type, ref)
                except ApiError:
                    raise ApiError(
                        422,
                        f"{ref_type} {ref} does not exist",
                        field=names.get(ref_field, f"body.{ref_field}"),
                    ) from None
                if referenced.status != "succeeded":
                    raise ApiError(422, f"{ref_type} {ref} is {referenced.status}, not succeeded",
                                   field=names.get(ref_field, f"body.{ref_field}"))  # fmt: skip
                if ref_field == "base_model_id" and referenced.kind != "surrogate":
                    raise ApiError(422, f"model {ref} is a {referenced.kind} model, not a surrogate",
                                   field="body.base_model_id")  # fmt: skip
        rec = cls(
            name=meta.name,
            status="queued",
            params=params,
            metrics={},
            tags=list(dict.fromkeys(meta.tags)),
            notes=meta.notes,
            seed=seed,
            software_version=__version__,
            code_revision=code_revision(),
            origin="api",
            created_at=utcnow(),
            **fields,
        )
        session.add(rec)
        session.flush()
        store.enqueue(session, record_type, params, rec)
        session.flush()
        out = to_public(rec, session)
    if sup is not None:
        sup.wake()
    response.headers["Location"] = f"{API}/{record_type}s/{out['id']}"
    return out


def _check_model(session: Any, model_id: int, field: str) -> None:
    try:
        rec = get_record(session, "model", model_id)
    except ApiError:
        raise ApiError(422, f"model {model_id} does not exist", field=field) from None
    if rec.status != "succeeded":
        raise ApiError(422, f"model {model_id} is {rec.status}, not succeeded", field=field)


def _preset_sizes(body: DatasetCreate) -> tuple[int, float]:
    runs, duration = body.runs, body.duration_s
    if body.preset is not None and (runs is None or duration is None):
        try:
            from core.data.presets import DATASET_PRESETS
        except ImportError:
            raise ApiError(
                422, "dataset presets are not available in this build", field="body.preset"
            ) from None
        kind = body.plant.plant
        p_runs, p_duration = DATASET_PRESETS[body.preset]["rig" if kind == "hardware" else kind]
        runs = runs if runs is not None else int(p_runs)
        duration = duration if duration is not None else float(p_duration)
    assert runs is not None and duration is not None
    return runs, duration


def build_routers() -> list[APIRouter]:
    datasets = make_record_router("dataset")
    models = make_record_router("model")
    experiments = make_record_router("experiment")
    pipelines = make_record_router("pipeline")

    @datasets.post(
        "", status_code=202, response_model=PUBLIC["dataset"], summary="Generate a dataset (a job)"
    )
    def create_dataset(
        body: DatasetCreate, db: DbDep, sup: SupervisorDep, response: Response
    ) -> dict[str, Any]:
        runs, duration = _preset_sizes(body)
        params = {
            "plant": body.plant.model_dump(mode="json"),
            "runs": runs,
            "duration_s": duration,
            "seed": body.seed,
            "preset": body.preset,
            "signal": _validate_signal(body.signal, duration),
        }
        return _create(db, sup, response, "dataset", body, params, body.seed, plant=body.plant.plant, runs=runs,
                       duration_s=duration)  # fmt: skip

    @models.post(
        "", status_code=202, response_model=PUBLIC["model"], summary="Train a surrogate or error model"
    )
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
        return _create(db, sup, response, "model", body, params, body.seed, kind=body.kind,
                       dataset_id=body.dataset_id, base_model_id=body.base_model_id)  # fmt: skip

    @experiments.post(
        "", status_code=202, response_model=PUBLIC["experiment"], summary="Run NEMPC closed loop"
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
                _check_model(session, plant_model.id, "body.plant.model.id")
        return _create(db, sup, response, "experiment", body, params, spec.seed, plant=spec.plant.plant,
                       model_id=model_id, ref_fields={"model_id": "body.model.id"})  # fmt: skip

    @pipelines.post("", status_code=202, response_model=PUBLIC["pipeline"], summary="Run the whole reproduce")
    def create_pipeline(
        body: PipelineCreate, db: DbDep, sup: SupervisorDep, response: Response
    ) -> dict[str, Any]:
        params = body.model_dump(mode="json", exclude={"name", "tags", "notes", "plant"})
        # reproduce takes this plant in the rig's place (core.experiments.reproduce.rig_spec)
        params["plant"] = body.plant.model_dump(mode="json") if body.plant is not None else None
        return _create(db, sup, response, "pipeline", body, params, body.seed, preset=body.preset)

    return [datasets, models, experiments, pipelines]
