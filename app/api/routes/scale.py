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


# ------------------------------------------------------------------------------- for the dashboard's pages
def scatter(
    points: list[tuple[Any, float, bool, int]],
    *,
    width: float = 220.0,
    height: float = 150.0,
    pad: float = 28.0,
    log_x: bool = False,
) -> dict[str, Any]:
    """Geometry of one hyper-parameter-vs-objective scatter as an inline SVG draws it.

    ``points``: (hyper-parameter value, objective, is best, model id). Numeric values go on a linear (or log)
    axis, others on evenly spaced categories. Returns ``{"dots": [{x, y, best, id, label}], "x_ticks",
    "y_ticks", width, height}`` in SVG user units (y grows downwards).
    """
    pts = [p for p in points if p[1] is not None and math.isfinite(p[1])]
    numeric = all(isinstance(p[0], int | float) and not isinstance(p[0], bool) for p in pts)
    if numeric:
        xs = [math.log10(float(p[0])) if log_x and float(p[0]) > 0 else float(p[0]) for p in pts]
        cats: list[Any] = []
    else:
        cats = sorted({str(p[0]) for p in pts})
        xs = [float(cats.index(str(p[0]))) for p in pts]
    ys = [float(p[1]) for p in pts]

    def span(v: list[float], margin: float) -> tuple[float, float]:
        lo, hi = (min(v), max(v)) if v else (0.0, 1.0)
        if hi - lo < 1e-12:
            lo, hi = lo - 0.5, hi + 0.5
        d = (hi - lo) * margin
        return lo - d, hi + d

    x0, x1 = span(xs, 0.08) if numeric else (-0.5, max(len(cats) - 0.5, 0.5))
    y0, y1 = span(ys, 0.08)

    def px(x: float) -> float:
        return pad + (x - x0) / (x1 - x0) * (width - 1.5 * pad)

    def py(y: float) -> float:
        return height - pad + -(y - y0) / (y1 - y0) * (height - 1.5 * pad)

    dots = [
        {"x": round(px(x), 2), "y": round(py(y), 2), "best": p[2], "id": p[3],
         "label": f"{p[0]} → {p[1]:.4g} (model {p[3]})"}
        for x, y, p in zip(xs, ys, pts, strict=True)
    ]  # fmt: skip
    if numeric:
        lo, hi = (min(xs), max(xs)) if xs else (0.0, 1.0)
        x_ticks = [
            {"x": round(px(v), 2), "text": f"{10**v:.2g}" if log_x else f"{v:.3g}"}
            for v in ((lo, hi) if hi > lo else (lo,))
        ]
    else:
        x_ticks = [{"x": round(px(float(i)), 2), "text": c} for i, c in enumerate(cats)]
    y_lo, y_hi = (min(ys), max(ys)) if ys else (0.0, 1.0)
    y_ticks = [{"y": round(py(v), 2), "text": f"{v:.3g}"} for v in ((y_lo, y_hi) if y_hi > y_lo else (y_lo,))]
    return {"dots": dots, "x_ticks": x_ticks, "y_ticks": y_ticks, "width": width, "height": height,
            "pad": pad}  # fmt: skip


def sweep_plots(detail: dict[str, Any]) -> list[dict[str, Any]]:
    """One scatter per hyper-parameter (learning rate on a log axis) of the scored trials."""
    from core.experiments.sweep import SEARCH_SPACE

    out = []
    for name in detail["hyper_parameters"]:
        pts = [
            (t["params"].get(name), t["objective"], t["best"], t["model_id"])
            for t in detail["trials"]
            if t["objective"] is not None and t["params"].get(name) is not None
        ]
        log_x = SEARCH_SPACE.get(name, ("",))[0] == "loguniform"
        out.append({"name": name, "log": log_x, **scatter(pts, log_x=log_x)})
    return out


#: The trials table's orders (?sort= on the dashboard's sweep page).
TRIAL_SORTS = ("objective", "-objective", "model_id", "-model_id", "status")


def sort_trials(trials: list[dict[str, Any]], sort: str) -> list[dict[str, Any]]:
    """``trials`` in the order ``sort`` names (unscored trials always last); unknown orders: by objective."""
    key = sort.lstrip("-")
    if sort not in TRIAL_SORTS or key == "objective":
        scored = sorted((t for t in trials if t["objective"] is not None), key=lambda t: t["objective"],
                        reverse=sort == "-objective")  # fmt: skip
        return scored + [t for t in trials if t["objective"] is None]
    return sorted(trials, key=lambda t: str(t[key]) if key == "status" else t[key], reverse=sort[0] == "-")


def _axis_values(values: list[Any], log: bool) -> tuple[list[float], list[dict[str, Any]]]:
    """Values mapped to [0, 1] on one axis (numbers by min–max, log10 if ``log``; others as categories) and the
    axis' ticks (position 0..1, text)."""
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        xs = [math.log10(float(v)) if log and float(v) > 0 else float(v) for v in values]
        lo, hi = min(xs), max(xs)
        d = hi - lo if hi - lo > 1e-12 else 1.0
        ticks = [{"pos": 0.0, "text": f"{10**lo:.2g}" if log else f"{lo:.3g}"}]
        if hi > lo:
            ticks.append({"pos": 1.0, "text": f"{10**hi:.2g}" if log else f"{hi:.3g}"})
        return [(x - lo) / d if hi > lo else 0.5 for x in xs], ticks
    cats = sorted({str(v) for v in values})
    n = max(len(cats) - 1, 1)
    pos = {c: (i / n if len(cats) > 1 else 0.5) for i, c in enumerate(cats)}
    return [pos[str(v)] for v in values], [{"pos": pos[c], "text": c} for c in cats]


def parallel_coordinates(
    detail: dict[str, Any], *, width: float = 760.0, height: float = 240.0, pad: float = 34.0
) -> dict[str, Any]:
    """Geometry of a parallel-coordinates SVG: one vertical axis per hyper-parameter and the objective, one
    polyline per scored trial (``best`` flags the sweep's best). Empty ``lines`` when no trial is scored."""
    from core.experiments.sweep import SEARCH_SPACE

    trials = [
        t for t in detail["trials"]
        if t["objective"] is not None and all(t["params"].get(h) is not None for h in detail["hyper_parameters"])
    ]  # fmt: skip
    names = [*detail["hyper_parameters"], "objective"]
    if not trials:
        return {"axes": [], "lines": [], "width": width, "height": height}
    step = (width - 2 * pad) / max(len(names) - 1, 1)
    axes, cols = [], []
    for i, name in enumerate(names):
        values = [t["objective"] if name == "objective" else t["params"][name] for t in trials]
        log = SEARCH_SPACE.get(name, ("",))[0] == "loguniform"
        pos, ticks = _axis_values(values, log)
        x = round(pad + i * step, 2)

        def y(p: float) -> float:
            return round(height - pad - p * (height - 2 * pad), 2)

        axes.append({"name": name, "x": x, "top": y(1.0), "bottom": y(0.0),
                     "ticks": [{"y": y(t["pos"]), "text": t["text"]} for t in ticks]})  # fmt: skip
        cols.append([(x, y(p)) for p in pos])
    lines = [
        {"points": " ".join(f"{c[k][0]},{c[k][1]}" for c in cols), "best": t["best"], "id": t["model_id"]}
        for k, t in enumerate(trials)
    ]
    lines.sort(key=lambda ln: ln["best"])  # the best drawn last, on top
    return {"axes": axes, "lines": lines, "width": width, "height": height}
