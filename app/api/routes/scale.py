"""Sweeps and experiment batches over REST (docs/ray.md): create, list and read the ``sweep`` and
``experiment_batch`` jobs.

Neither job has a record of its own: a sweep's trials are child :class:`~app.db.models.Model` records (tagged
``sweep-job-<id>``, ``job_id`` = the sweep's job) and a batch's rows live in ``artifacts/jobs/<id>/batch.json``.
``POST`` answers 202 with the job (``id`` = the job's id) and a Location; the detail routes assemble the job's
status, its summary and its trials / rows. The dashboard's pages (app/web/routes.py) render the same detail,
plus the scatter geometry :func:`scatter` gives.
"""

from __future__ import annotations

import importlib.util
import json
import math
from typing import Annotated, Any

from fastapi import Depends, Query, Response
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.api.deps import DbDep, ReadSessionDep, SettingsDep, SupervisorDep, require_token
from app.api.errors import PROBLEM_RESPONSES, ApiError, Problem, api_router
from app.api.routes.jobs import job_public
from app.api.routes.records import API, get_record
from app.api.schemas import (
    BatchCreate,
    BatchPublic,
    IdPath,
    Page,
    ScaleJob,
    Status,
    SweepCreate,
    SweepPublic,
)
from app.db.base import json_safe
from app.db.models import Job, Model
from app.jobs import store
from app.settings import Settings

router = api_router(
    prefix="/api/v1", tags=["scale-out"], dependencies=[Depends(require_token)], responses=PROBLEM_RESPONSES
)
#: REST collection → job kind.
KINDS = {"sweeps": "sweep", "experiment-batches": "experiment_batch"}
#: The file each kind's job process writes its results to (under artifacts/jobs/<id>/).
RESULT_FILE = {"sweep": "sweep.json", "experiment_batch": "batch.json"}
NEEDS_RAY = {503: {"model": Problem, "description": "Ray (or Ray Tune and Optuna) is not installed here"}}


def ray_missing(*modules: str) -> list[str]:
    """The modules of ``modules`` this installation lacks (checked without importing them)."""
    return [m for m in modules if importlib.util.find_spec(m) is None]


def _check_ref(session: Session, record_type: str, record_id: int, field: str) -> None:
    """404 when the referenced record does not exist, 409 when it is not (yet) usable: not succeeded."""
    try:
        rec = get_record(session, record_type, record_id)
    except ApiError:
        raise ApiError(404, f"{record_type} {record_id} does not exist", field=field) from None
    if rec.status != "succeeded" or not rec.artifact_dir:
        raise ApiError(409, f"{record_type} {record_id} is {rec.status}, not a succeeded {record_type}",
                       field=field)  # fmt: skip


def _enqueue(db: DbDep, sup: SupervisorDep, kind: str, params: dict[str, Any]) -> int:
    with db.write() as session:
        for field, rtype in (("dataset_id", "dataset"), ("model_id", "model")):
            if params.get(field) is not None:
                _check_ref(session, rtype, int(params[field]), f"body.{field}")
        job_id = int(store.enqueue(session, kind, params).id)
    if sup is not None:
        sup.wake()
    return job_id


def result_file(settings: Settings, job: Job) -> dict[str, Any]:
    """The job's sweep.json / batch.json (empty while there is none)."""
    path = settings.resolved_data_dir / "artifacts" / "jobs" / str(job.id) / RESULT_FILE[job.kind]
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _links(collection: str, job_id: int) -> dict[str, str]:
    return {"self": f"{API}/{collection}/{job_id}", "job": f"{API}/jobs/{job_id}"}


def _summary(kind: str, data: dict[str, Any]) -> dict[str, Any]:
    if kind == "sweep":
        return json_safe({k: v for k, v in data.items() if k != "table"})
    rows, table = data.get("rows") or [], data.get("table") or []
    return {"experiments": len(rows), "groups": len(table)} if data else {}


def scale_job(settings: Settings, job: Job, collection: str) -> dict[str, Any]:
    data = result_file(settings, job) if job.status == "succeeded" else {}
    return {"id": job.id, "job": job_public(job), "summary": _summary(job.kind, data),
            "links": _links(collection, job.id)}  # fmt: skip


def get_scale_job(session: Session, job_id: int, kind: str) -> Job:
    job = session.get(Job, job_id)
    if job is None or job.kind != kind:
        raise ApiError(404, f"no {kind.replace('_', ' ')} job {job_id}")
    return job


def _objective(m: Model) -> float | None:
    v = (m.metrics or {}).get("objective")
    return float(v) if isinstance(v, int | float) and math.isfinite(float(v)) else None


def sweep_detail(session: Session, settings: Settings, job: Job) -> dict[str, Any]:
    """The sweep's job, summary and trials (sorted by objective, best first; unscored trials last)."""
    from core.experiments.sweep import SEARCH_SPACE

    tag = f"sweep-job-{job.id}"
    models = [
        m for m in session.scalars(select(Model).where(Model.job_id == job.id)) if tag in (m.tags or [])
    ]
    models.sort(key=lambda m: (_objective(m) is None, _objective(m) or 0.0, m.id))
    hyper = list(SEARCH_SPACE)
    trials = [
        {
            "model_id": m.id,
            "name": m.name,
            "status": m.status,
            "best": "best" in (m.tags or []),
            "objective": _objective(m),
            "params": json_safe({k: (m.params or {}).get(k) for k in hyper}),
            "metrics": json_safe(m.metrics or {}),
            "error": m.error,
            "links": {"model": f"{API}/models/{m.id}", "page": f"/models/{m.id}"},
        }
        for m in models
    ]
    best = next((t["model_id"] for t in trials if t["best"]), None)
    return {**scale_job(settings, job, "sweeps"), "best_model_id": best, "hyper_parameters": hyper,
            "trials": trials}  # fmt: skip


def batch_detail(settings: Settings, job: Job) -> dict[str, Any]:
    """The batch's job, summary, rows and aggregate table (batch.json; empty until the job succeeded)."""
    data = result_file(settings, job) if job.status == "succeeded" else {}
    return {**scale_job(settings, job, "experiment-batches"), "rows": json_safe(data.get("rows") or []),
            "table": json_safe(data.get("table") or [])}  # fmt: skip


def list_scale_jobs(
    session: Session, settings: Settings, kind: str, status: str | None, limit: int, offset: int
) -> dict[str, Any]:
    q = select(Job).where(Job.kind == kind)
    if status is not None:
        q = q.where(Job.status == status)
    total = session.scalar(select(func.count()).select_from(q.subquery())) or 0
    jobs = session.scalars(q.order_by(Job.id.desc()).limit(limit).offset(offset)).all()
    collection = next(c for c, k in KINDS.items() if k == kind)
    return {"items": [scale_job(settings, j, collection) for j in jobs], "total": total, "limit": limit,
            "offset": offset}  # fmt: skip


# ------------------------------------------------------------------------------------------------- routes
@router.post(
    "/sweeps",
    status_code=202,
    response_model=SweepPublic,
    summary="Start a hyper-parameter sweep (a job on Ray Tune)",
    responses=NEEDS_RAY,
)
def create_sweep(
    body: SweepCreate, db: DbDep, sup: SupervisorDep, settings: SettingsDep, response: Response
) -> dict[str, Any]:
    missing = ray_missing("ray", "optuna")
    if missing:
        raise ApiError(503, f"a sweep needs Ray Tune and Optuna ({', '.join(missing)} missing here): "
                       "pip install -e '.[ray]'")  # fmt: skip
    job_id = _enqueue(db, sup, "sweep", body.model_dump(mode="json"))
    response.headers["Location"] = f"{API}/sweeps/{job_id}"
    with db.read() as session:
        return sweep_detail(session, settings, get_scale_job(session, job_id, "sweep"))


@router.get("/sweeps", response_model=Page[ScaleJob], summary="List sweeps")
def list_sweeps(
    session: ReadSessionDep,
    settings: SettingsDep,
    status: Annotated[Status | None, Query(description="Only sweeps with this status")] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0,
) -> dict[str, Any]:
    return list_scale_jobs(session, settings, "sweep", status, limit, offset)


@router.get("/sweeps/{job_id}", response_model=SweepPublic, summary="One sweep: its job and its trials")
def get_sweep(job_id: IdPath, session: ReadSessionDep, settings: SettingsDep) -> dict[str, Any]:
    return sweep_detail(session, settings, get_scale_job(session, job_id, "sweep"))


@router.post(
    "/experiment-batches",
    status_code=202,
    response_model=BatchPublic,
    summary="Start an experiment batch (seeds × rig instances × controller settings)",
    responses=NEEDS_RAY,
)
def create_batch(
    body: BatchCreate, db: DbDep, sup: SupervisorDep, settings: SettingsDep, response: Response
) -> dict[str, Any]:
    if settings.executor == "ray" and ray_missing("ray"):
        raise ApiError(503, "this service runs with SOFTMPC_EXECUTOR=ray but Ray is not installed here: "
                       "pip install -e '.[ray]'")  # fmt: skip
    experiment = body.experiment()
    params: dict[str, Any] = {
        "seeds": body.seeds,
        "instance_seeds": body.instance_seeds,
        "experiment": experiment.model_dump(mode="json"),
    }
    if body.controllers is not None:
        params["controllers"] = {
            label: cfg.model_dump(mode="json", exclude_unset=True) for label, cfg in body.controllers.items()
        }
    model_id = experiment.model.id if experiment.model.kind == "record" else None
    with db.read() as session:
        if model_id is not None:
            _check_ref(session, "model", model_id, "body.model.id")
    job_id = _enqueue(db, sup, "experiment_batch", params)
    response.headers["Location"] = f"{API}/experiment-batches/{job_id}"
    with db.read() as session:
        return batch_detail(settings, get_scale_job(session, job_id, "experiment_batch"))


@router.get("/experiment-batches", response_model=Page[ScaleJob], summary="List experiment batches")
def list_batches(
    session: ReadSessionDep,
    settings: SettingsDep,
    status: Annotated[Status | None, Query(description="Only batches with this status")] = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0,
) -> dict[str, Any]:
    return list_scale_jobs(session, settings, "experiment_batch", status, limit, offset)


@router.get(
    "/experiment-batches/{job_id}",
    response_model=BatchPublic,
    summary="One experiment batch: its job, rows and aggregate table",
)
def get_batch(job_id: IdPath, session: ReadSessionDep, settings: SettingsDep) -> dict[str, Any]:
    return batch_detail(settings, get_scale_job(session, job_id, "experiment_batch"))


# /batches: the dashboard's word for the same resource (scripts may use either; the schema lists one)
router.add_api_route("/batches", create_batch, methods=["POST"], status_code=202, response_model=BatchPublic,
                     include_in_schema=False)  # fmt: skip
router.add_api_route(
    "/batches", list_batches, methods=["GET"], response_model=Page[ScaleJob], include_in_schema=False
)
router.add_api_route("/batches/{job_id}", get_batch, methods=["GET"], response_model=BatchPublic,
                     include_in_schema=False)  # fmt: skip
