"""HTML pages of the operator dashboard. Server-rendered shells; the browser fills them from ``/api/v1``.

Every page is a Jinja2 template in ``web/templates`` plus a small ES module in ``web/static/js`` that calls the
JSON API (same origin; the session cookie authenticates it) and draws plots with the vendored uPlot. Pages send
a strict Content-Security-Policy: nothing is fetched from, or sent to, anywhere but this service.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Form, HTTPException, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from fastapi.templating import Jinja2Templates

from app.settings import ROOT
from app.web.auth import (
    SESSION_COOKIE,
    SESSION_MAX_AGE_S,
    logged_in,
    safe_next,
    token_matches,
    token_required,
)
from app.web.forms import (
    FORM_DEFAULTS,
    FORMS,
    factory_defaults,
    fields_from_schema,
    operator_text,
    request_schema,
)
from core.version import __version__

templates = Jinja2Templates(directory=str(ROOT / "web" / "templates"))

#: Sent with every page. 'self' only: the vendored libraries, our scripts, the API and the /viser/ iframe.
CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
    "connect-src 'self'; frame-src 'self'; object-src 'none'; base-uri 'self'; form-action 'self'; "
    "frame-ancestors 'self'"
)

#: The navigation bar: (path, label).
NAV: list[tuple[str, str]] = [
    ("/", "Overview"),
    ("/datasets", "Datasets"),
    ("/models", "Models"),
    ("/experiments", "Experiments"),
    ("/pipelines", "Pipelines"),
    ("/jobs", "Jobs"),
    ("/compare", "Compare"),
    ("/sweeps", "Sweeps"),
    ("/batches", "Batches"),
    ("/new/reproduce", "Reproduce the paper"),
]

#: Record kinds with a list page and a detail page: kind → (API collection, singular label).
RECORDS: dict[str, tuple[str, str]] = {
    "datasets": ("/api/v1/datasets", "Dataset"),
    "models": ("/api/v1/models", "Model"),
    "experiments": ("/api/v1/experiments", "Experiment"),
    "pipelines": ("/api/v1/pipelines", "Pipeline"),
    "jobs": ("/api/v1/jobs", "Job"),
}

router = APIRouter(include_in_schema=False)


def _render(request: Request, template: str, status_code: int = 200, **context: Any) -> Response:
    if not logged_in(request):
        target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
        return RedirectResponse(f"/login?next={_quote(target)}", status_code=303)
    return _page(request, template, status_code, **context)


def _page(request: Request, template: str, status_code: int = 200, **context: Any) -> Response:
    base = {
        "nav": NAV,
        "path": request.url.path,
        "version": __version__,
        "token_required": token_required(request),
        "show_logout": token_required(request) and logged_in(request),
        "api": "/api/v1",
    }
    response = templates.TemplateResponse(request, template, {**base, **context}, status_code=status_code)
    response.headers["Content-Security-Policy"] = CSP
    response.headers["X-Content-Type-Options"] = "nosniff"
    response.headers["Referrer-Policy"] = "same-origin"
    response.headers["Cache-Control"] = "no-store"
    return response


def _quote(text: str) -> str:
    from urllib.parse import quote

    return quote(text, safe="/")


@router.get("/", response_class=HTMLResponse)
def overview(request: Request) -> Response:
    return _render(request, "overview.html", page="overview", title="Overview")


@router.get("/compare", response_class=HTMLResponse)
def compare(request: Request) -> Response:
    return _render(request, "compare.html", page="compare", title="Compare experiments")


@router.get("/new/{form}", response_class=HTMLResponse)
def new_form(request: Request, form: str) -> Response:
    if form not in FORMS:
        raise HTTPException(404, f"no form {form!r}")
    api_path, title, redirect = FORMS[form]
    openapi = request.app.openapi()
    schema = request_schema(openapi, api_path)
    defaults = {**factory_defaults(form), **FORM_DEFAULTS.get(form, {})}
    fields = fields_from_schema(openapi, schema, defaults=defaults) if schema else []
    return _render(
        request,
        "form.html",
        page="form",
        title=title,
        form=form,
        api_path=api_path,
        redirect=redirect,
        fields=fields,
        description=operator_text(" ".join((schema or {}).get("description", "").split("\n\n")[0].split())),
        available=schema is not None,
        presets=experiment_presets() if form in ("experiment", "batch") else {},
    )


def experiment_presets() -> dict[str, dict[str, Any]]:
    """The closed-loop settings of the reproduce presets (``core.experiments.reproduce.EXPERIMENT_PRESETS``) as
    form values: the planner's population, horizon, knots and control period (s), and the step reference's
    number of targets and hold time (s). Keyed by the last part of a field's path."""
    try:
        from core.experiments.reproduce import EXPERIMENT_PRESETS
    except Exception:  # core being reshaped: the form works without presets
        return {}
    out: dict[str, dict[str, Any]] = {}
    for name, p in EXPERIMENT_PRESETS.items():
        out[name] = {
            "population": p.population,
            "horizon": p.horizon,
            "knots": p.knots,
            "control_dt": p.control_dt,
            "n": p.n_steps,
            "hold_s": p.hold_s,
            "seconds": p.n_steps * p.hold_s,
        }
    return out


def _list_page(kind: str) -> Any:
    api_path, label = RECORDS[kind]

    def page(request: Request) -> Response:
        return _render(
            request,
            "list.html",
            page="list",
            title=label + "s",
            kind=kind,
            label=label,
            api_path=api_path,
            new_form=_new_form_for(kind),
        )

    return page


def _detail_page(kind: str) -> Any:
    api_path, label = RECORDS[kind]

    def page(request: Request, record_id: str) -> Response:
        if not record_id.replace("-", "").replace("_", "").isalnum():
            raise HTTPException(404, "page not found")
        if logged_in(request) and not _record_exists(request, kind, record_id):
            return _not_found(request, kind, label, record_id)
        return _render(
            request,
            f"{kind}_detail.html",
            page="detail",
            title=f"{label} {record_id}",
            kind=kind,
            label=label,
            api_path=api_path,
            record_id=record_id,
        )

    return page


def _not_found(request: Request, kind: str, label: str, record_id: str | int) -> Response:
    """The page of a record that does not exist (404): says so, with a link to the kind's list."""
    return _render(
        request,
        "not_found.html",
        status_code=404,
        page="not-found",
        title=f"{label} {record_id} not found",
        kind=kind,
        label=label,
        plural=label + ("es" if label.endswith("ch") else "s"),
        record_id=record_id,
    )


def _record_exists(request: Request, kind: str, record_id: str) -> bool:
    """Whether record ``record_id`` of ``kind`` is in the database (True when that cannot be told here)."""
    db = getattr(request.app.state, "db", None)
    if db is None:
        return True
    if not record_id.isdigit() or not 1 <= int(record_id) <= 2**53:
        return False
    from app.db.models import RECORD_CLASSES, Job

    cls = Job if kind == "jobs" else RECORD_CLASSES.get(kind[:-1])
    if cls is None:
        return True
    with db.read() as session:
        return session.get(cls, int(record_id)) is not None


# Explicit routes per kind (no catch-all "/{kind}", which would shadow routes other parts register later).
for _kind in RECORDS:
    router.add_api_route(f"/{_kind}", _list_page(_kind), methods=["GET"], response_class=HTMLResponse)
    router.add_api_route(
        f"/{_kind}/{{record_id}}", _detail_page(_kind), methods=["GET"], response_class=HTMLResponse
    )


def _new_form_for(kind: str) -> tuple[str, str] | None:
    return {
        "datasets": ("/new/dataset", "New dataset"),
        "models": ("/new/model", "Train a model"),
        "experiments": ("/new/experiment", "New experiment"),
        "pipelines": ("/new/reproduce", "Reproduce the paper"),
    }.get(kind)


#: The estimate's bench: generations timed after one warm-up (the median is used), and its limits.
ESTIMATE_REPEATS = 3
ESTIMATE_MAX_POPULATION = 20_000
_estimate_lock = threading.Lock()


@router.get("/new/experiment/estimate")
def estimate_experiment(
    request: Request,
    population: int,
    horizon: int,
    knots: int = 1,
    control_dt: float = 0.01,
    steps: int | None = None,
    model_id: int | None = None,
) -> dict[str, Any]:
    """A quick bench of the chosen planner and model on this service's CPU (one warm-up and ``ESTIMATE_REPEATS``
    NEMPC generations from a fixed state): the median time of a control step (ms) and, for ``steps`` control
    steps, the estimated wall time (s) of a simulated run and how it compares to real time. JSON; 422 naming the
    parameter on bad input. One bench at a time (409 while another runs)."""
    if not logged_in(request):
        raise HTTPException(401, "log in first")
    problems = []
    if not 8 <= population <= ESTIMATE_MAX_POPULATION:
        problems.append(f"population: between 8 and {ESTIMATE_MAX_POPULATION} for an estimate")
    if not 1 <= horizon <= 200:
        problems.append("horizon: between 1 and 200")
    if not 1 <= knots <= horizon:
        problems.append("knots: between 1 and horizon")
    if not 0 < control_dt <= 1:
        problems.append("control_dt: in (0, 1] s")
    if steps is not None and not 1 <= steps <= 10_000_000:
        problems.append("steps: between 1 and 10 000 000")
    if problems:
        raise HTTPException(422, "; ".join(problems))
    if not _estimate_lock.acquire(blocking=False):
        raise HTTPException(409, "another estimate is running; try again in a few seconds")
    try:
        step_ms, model = _bench_step_ms(request, population, horizon, knots, model_id)
    finally:
        _estimate_lock.release()
    out: dict[str, Any] = {
        "population": population,
        "horizon": horizon,
        "model": model,
        "step_ms": step_ms,
        "control_period_ms": control_dt * 1e3,
        "real_time_factor": step_ms / (control_dt * 1e3),
        "steps": steps,
        "wall_s": None if steps is None else steps * step_ms / 1e3,
        "repeats": ESTIMATE_REPEATS,
    }
    return out


def _bench_step_ms(
    request: Request, population: int, horizon: int, knots: int, model_id: int | None
) -> tuple[float, str]:
    import statistics
    import time

    import numpy as np

    from core.control import NEMPC, NEMPCConfig
    from core.learning.loader import AnalyticalModelRef, BundleModelRef, load_model
    from core.state import default_x0

    if model_id is None:
        net, label = load_model(AnalyticalModelRef()), "analytical"
    else:
        path = _model_dir(request, model_id)
        net, label = load_model(BundleModelRef(path=str(path))), f"model {model_id}"
    cfg = NEMPCConfig(population=population, horizon=horizon, knots=knots, seed=0)
    ctrl = NEMPC(net, cfg, "cpu")
    x0 = default_x0()
    x0[:4] = 200.0
    goal = np.zeros(8)
    goal[6:] = (0.4, -0.3)
    ctrl.reset(x0)
    ctrl.step(x0, goal)  # warm-up
    times = []
    for _ in range(ESTIMATE_REPEATS):
        t0 = time.perf_counter()
        ctrl.step(x0, goal)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3, label


def _model_dir(request: Request, model_id: int) -> Path:
    from app.db.models import Model

    db = request.app.state.db
    with db.read() as session:
        rec = session.get(Model, model_id) if 1 <= model_id <= 2**53 else None
        if rec is None or rec.status != "succeeded" or not rec.artifact_dir:
            raise HTTPException(422, f"model_id: model {model_id} is not a succeeded model")
        data = request.app.state.settings.resolved_data_dir
        path = (data / rec.artifact_dir).resolve()
    if not path.is_relative_to(data) or not path.is_dir():
        raise HTTPException(422, f"model_id: model {model_id} has no bundle")
    return path


@router.post("/live/follow", status_code=204)
def live_follow(request: Request, experiment: str) -> Response:
    """The next live-view browser to connect follows ``experiment`` (the experiment page calls this just before
    it loads its /viser/ iframe; selection is per browser). 204 also when the live view is off."""
    if not logged_in(request):
        raise HTTPException(401, "log in first")
    if not experiment.isdigit() or len(experiment) > 18:
        raise HTTPException(422, "experiment: an experiment id")
    live = getattr(request.app.state, "live", None)
    if live is not None and hasattr(live, "follow_next"):
        live.follow_next(experiment)
    return Response(status_code=204)


# ------------------------------------------------------------------------ sweeps and experiment batches
# Server-rendered from the same detail the REST API gives (app/api/routes/scale.py); plots are inline SVG.


def _scale_page(
    request: Request, template: str, kind: str, job_id: int | None, sort: str = "objective", **context: Any
) -> Response:
    if not logged_in(request):
        return _render(request, template)
    import app.web.charts as charts
    from app.api.routes import scale

    db = getattr(request.app.state, "db", None)
    if db is None:
        raise HTTPException(503, "the database is not open yet")
    settings = request.app.state.settings
    with db.read() as session:
        if job_id is None:
            items = scale.list_scale_jobs(session, settings, kind, None, 200, 0)["items"]
            return _render(request, template, items=items, **context)
        job = session.get(scale.Job, job_id) if 1 <= job_id <= 2**53 else None
        if job is None or job.kind != kind:
            plural, label = ("sweeps", "Sweep") if kind == "sweep" else ("batches", "Batch")
            return _not_found(request, plural, label, job_id)
        if kind == "sweep":
            detail = scale.sweep_detail(session, settings, job)
            context.update(
                trials=charts.sort_trials(detail["trials"], sort),
                plots=charts.sweep_plots(detail),
                parallel=charts.parallel_coordinates(detail),
                sort=sort if sort in charts.TRIAL_SORTS else "objective",
            )
        else:
            detail = scale.batch_detail(settings, job)
    return _render(request, template, detail=detail, job_id=job_id, **context)


@router.get("/sweeps", response_class=HTMLResponse)
def sweeps_list(request: Request) -> Response:
    return _scale_page(request, "sweeps_list.html", "sweep", None, page="sweeps", title="Sweeps")


@router.get("/sweeps/{job_id}", response_class=HTMLResponse)
def sweeps_detail(request: Request, job_id: int, sort: str = "objective") -> Response:
    return _scale_page(request, "sweeps_detail.html", "sweep", job_id, sort, page="sweeps",
                       title=f"Sweep {job_id}")  # fmt: skip


@router.get("/batches", response_class=HTMLResponse)
def batches_list(request: Request) -> Response:
    return _scale_page(
        request, "batches_list.html", "experiment_batch", None, page="batches", title="Batches"
    )


@router.get("/batches/{job_id}", response_class=HTMLResponse)
def batches_detail(request: Request, job_id: int) -> Response:
    return _scale_page(request, "batches_detail.html", "experiment_batch", job_id, page="batches",
                       title=f"Batch {job_id}")  # fmt: skip


# ---------------------------------------------------------------------------------------------- login


login_router = APIRouter(include_in_schema=False)


@login_router.get("/login", response_class=HTMLResponse)
def login_page(request: Request, next: str = "/") -> Response:
    return _page(request, "login.html", page="login", title="Log in", next=safe_next(next), error=None)


@login_router.post("/login", response_class=HTMLResponse)
def login(request: Request, token: str = Form(""), next: str = Form("/")) -> Response:
    if not token_matches(request, token):
        return _page(
            request,
            "login.html",
            status_code=401,
            page="login",
            title="Log in",
            next=safe_next(next),
            error="That token is not the one this service was started with.",
        )
    response = RedirectResponse(safe_next(next), status_code=303)
    if token_required(request):
        response.set_cookie(
            SESSION_COOKIE,
            token,
            max_age=SESSION_MAX_AGE_S,
            httponly=True,
            samesite="strict",
            secure=request.url.scheme == "https",
            path="/",
        )
    return response


@login_router.post("/logout")
def logout() -> Response:
    response = RedirectResponse("/login", status_code=303)
    response.delete_cookie(SESSION_COOKIE, path="/")
    return response
