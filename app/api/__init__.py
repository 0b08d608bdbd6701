"""The REST API under /api/v1 and the service's records and jobs."""

from __future__ import annotations

from fastapi import APIRouter, Depends, FastAPI

from app.api.deps import require_token
from app.api.errors import (
    PROBLEM_RESPONSES,
    BodyLimit,
    StrictJSONRoute,
    install_error_handlers,
    problem_openapi,
)

API_PREFIX = "/api/v1"


def register(app: FastAPI) -> None:
    """Mount every REST router (this is the one place), error handlers, start-up hooks, readiness checks.

    Under /api/v1 (token-protected when configured): one router per resource (datasets, models, experiments,
    pipelines, jobs, sweeps and experiment batches), analysis, export and simulate; the e-stop; /healthz and
    /readyz outside it."""
    from app.api import service
    from app.api.routes import (
        analysis,
        datasets,
        experiments,
        export,
        health,
        jobs,
        models,
        pipelines,
        safety,
        scale,
        simulate,
    )

    if not hasattr(app.state, "readiness_checks"):
        app.state.readiness_checks = {}
    api = APIRouter(
        prefix=API_PREFIX,
        dependencies=[Depends(require_token)],
        responses=PROBLEM_RESPONSES,
        route_class=StrictJSONRoute,
    )
    for resource in (datasets, models, experiments, pipelines):
        api.include_router(resource.router)
    api.include_router(jobs.router)
    api.include_router(analysis.router)
    api.include_router(export.router)
    api.include_router(simulate.router)
    app.include_router(api)
    app.include_router(health.router)
    app.include_router(safety.router)  # POST /api/v1/estop (core/hardware)
    app.include_router(scale.router)  # /api/v1/sweeps, /api/v1/experiment-batches
    install_error_handlers(app)
    app.add_middleware(BodyLimit)
    app.add_middleware(jobs.StreamLimit, limit=app.state.settings.max_event_streams)
    app.openapi = problem_openapi(app)  # type: ignore[method-assign]
    app.state.startup_hooks.append(service.startup)
    app.state.shutdown_hooks.append(service.shutdown)
    service.register_readiness(app)
