"""What every create route shares: referenced records checked before anything is written, the record and its
job created in one transaction (202 with the record, its ``job_id`` and a Location)."""

from __future__ import annotations

import json
from typing import Any

from fastapi import Response

from app.api.deps import DbDep, SupervisorDep
from app.api.errors import ApiError
from app.api.routes.records import API, artifact_root, get_record, to_public
from app.api.schemas import DatasetCreate, RecordMeta
from app.db.base import utcnow
from app.db.models import RECORD_CLASSES
from app.jobs import store
from app.settings import Settings
from core.version import __version__, code_revision


def validate_signal(spec: dict[str, Any] | None, duration_s: float) -> dict[str, Any] | None:
    """Check a signal spec by building it (core.signals raises SignalError naming what is wrong)."""
    if spec is None:
        return None
    from core.signals import make_signal

    try:
        make_signal(spec, min(duration_s, 1.0), 0)
    except Exception as exc:  # whatever building the signal rejects is the client's input
        raise ApiError(422, f"invalid signal spec: {exc}"[:500], field="body.signal") from None
    return spec


def create_record(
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


def check_model(session: Any, model_id: int, field: str) -> Any:
    """The succeeded model record ``model_id``, or a 422 naming ``field``."""
    try:
        rec = get_record(session, "model", model_id)
    except ApiError:
        raise ApiError(422, f"model {model_id} does not exist", field=field) from None
    if rec.status != "succeeded":
        raise ApiError(422, f"model {model_id} is {rec.status}, not succeeded", field=field)
    return rec


def model_dt(settings: Settings, rec: Any) -> float | None:
    """The step (s) of a recorded model, from its bundle's metadata (None when it cannot be read)."""
    root = artifact_root(settings, rec)
    try:
        meta = json.loads((root / "metadata.json").read_text()) if root is not None else {}
        return float(meta["dt"]) if "dt" in meta else None
    except (OSError, ValueError, TypeError):
        return None


def check_planner_dt(planner_dt: float, dt: float | None, what: str) -> None:
    """A planner whose model step differs from the model's is a 422 naming ``body.planner.dt``."""
    if dt is not None and abs(planner_dt - dt) > 1e-9:
        raise ApiError(422, f"the planner's dt {planner_dt:g} s differs from {what}'s step {dt:g} s",
                       field="body.planner.dt")  # fmt: skip


def preset_sizes(body: DatasetCreate) -> tuple[int, float]:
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
