"""The e-stop: ``POST /api/v1/estop`` stops every experiment on this machine; ``GET /api/v1/hardware`` lists robots.

Simulated experiments (experiment and experiment-batch jobs on any plant but hardware) are cancelled, as
``POST /api/v1/jobs/{id}/cancel`` does (a queued one at once, a running one stops at its next control step and
keeps the steps done so far); the answer's ``cancelled`` names each. Hardware runs are vented:

The request is handled at once (no database, no job queue): :func:`core.hardware.estop.trigger_estop` signals
each run's plant on its loopback control socket (the plant's listener thread sends the safe command on its own
transport and stops the run with an "estop" record) and sends the safe command straight to each robot too. The
dashboard and the viser panel call this endpoint. It reaches the runs registered in ``<data_dir>/hardware``
(or ``$SOFTMPC_HARDWARE_REGISTRY``) and in :func:`core.hardware.estop.default_registry_dir` where that differs
(where a worker started with the service's environment registers by default)."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from fastapi import Depends, Request
from pydantic import BaseModel, Field
from sqlalchemy import select
from starlette.concurrency import run_in_threadpool

from app.api.deps import SettingsDep, SupervisorDep, require_token
from app.api.errors import PROBLEM_RESPONSES, api_router
from app.db.engine import Database
from app.db.models import ACTIVE, RECORD_CLASSES, Job
from app.jobs import store
from app.settings import Settings
from core.hardware.estop import active_entries, default_registry_dir, trigger_estop

router = api_router(
    prefix="/api/v1", tags=["safety"], dependencies=[Depends(require_token)], responses=PROBLEM_RESPONSES
)


class EstopRequest(BaseModel):
    reason: str = Field("e-stop from the REST API", max_length=200, description="Recorded with the stop")


class EstopDelivery(BaseModel):
    pid: int
    name: str = ""
    acknowledged: bool = Field(description="The run's plant confirmed it vented and stopped")
    direct: bool | None = Field(None, description="The safe command was also sent straight to the robot")
    ack_s: float | None = Field(None, description="Round trip to the plant's acknowledgement (s)")
    error: str | None = None
    direct_error: str | None = None


class EstopCancelled(BaseModel):
    job_id: int
    kind: str = Field(description="The job's kind: experiment or experiment_batch")
    record_type: str | None = None
    record_id: int | None = None
    name: str = Field("", description="The record's display name (its name, else e.g. 'experiment 7')")
    was: str = Field(description="The job's status when the e-stop came: queued or running")


class EstopResult(BaseModel):
    t: float = Field(description="Server time of the e-stop (epoch s)")
    runs: list[EstopDelivery] = Field(description="Hardware runs vented")
    cancelled: list[EstopCancelled] = Field(
        default_factory=list, description="Simulated experiments cancelled (queued or running)"
    )


#: Job kinds that run closed-loop experiments.
EXPERIMENT_KINDS = ("experiment", "experiment_batch")


def _on_hardware(params: dict[str, Any]) -> bool:
    """Whether a job's parameters put it on a robot (``plant`` "hardware", or a plant spec of that kind)."""
    plant = (params or {}).get("plant")
    if isinstance(plant, dict):
        plant = plant.get("plant") or plant.get("kind")
    return plant == "hardware"


def cancel_simulated(db: Database) -> list[dict[str, Any]]:
    """Cancel every queued or running simulated experiment job; what was cancelled, oldest first."""
    out: list[dict[str, Any]] = []
    with db.write() as session:
        jobs = session.scalars(
            select(Job).where(Job.kind.in_(EXPERIMENT_KINDS), Job.status.in_(ACTIVE)).order_by(Job.id)
        ).all()
        for job in jobs:
            if _on_hardware(job.params):
                continue
            was = job.status
            job.cancel_requested = True
            if was == "queued":
                store.finish(session, job, "cancelled", error="cancelled by the e-stop before it started")
            name = ""
            cls = RECORD_CLASSES.get(job.record_type or "")
            if cls is not None and job.record_id is not None:
                rec = session.get(cls, job.record_id)
                name = (getattr(rec, "name", None) or "") if rec is not None else ""
            if not name:
                label = (job.record_type or job.kind).replace("_", " ")
                name = f"{label} {job.record_id if job.record_id is not None else job.id}"
            out.append(
                {
                    "job_id": job.id,
                    "kind": job.kind,
                    "record_type": job.record_type,
                    "record_id": job.record_id,
                    "name": name,
                    "was": was,
                }
            )
    return out


def registry_dirs(settings: Settings) -> list[Path]:
    """The service's registry and, if it differs, the one a worker started with this environment defaults to."""
    env = os.environ.get("SOFTMPC_HARDWARE_REGISTRY")
    first = Path(env).expanduser().resolve() if env else settings.resolved_data_dir / "hardware"
    dirs = [first]
    if default_registry_dir() != first:
        dirs.append(default_registry_dir())
    return dirs


def _estop_all(settings: Settings, reason: str) -> list[dict[str, Any]]:
    return [r for d in registry_dirs(settings) for r in trigger_estop(d, reason)]


def _entries(settings: Settings) -> list[dict[str, Any]]:
    return [e for d in registry_dirs(settings) for e in active_entries(d)]


@router.post(
    "/estop", response_model=EstopResult, summary="E-stop: vent every robot, cancel every simulated run"
)
async def estop(
    request: Request, settings: SettingsDep, sup: SupervisorDep, body: EstopRequest | None = None
) -> dict[str, Any]:
    """Vent every registered robot to its safe pressure and stop its run (each within one control period), and
    cancel every queued or running simulated experiment (``cancelled``). The robots come first."""
    reason = (body or EstopRequest()).reason
    t = time.time()
    reports = await run_in_threadpool(_estop_all, settings, reason)
    # venting never waits for the database: without one (not open yet) there is nothing simulated to cancel
    db: Database | None = getattr(request.app.state, "db", None)
    cancelled = await run_in_threadpool(cancel_simulated, db) if db is not None else []
    if cancelled and sup is not None:
        sup.wake()
    return {"t": t, "runs": reports, "cancelled": cancelled}


class HardwareRun(BaseModel):
    pid: int
    name: str
    robot: dict[str, Any]
    registered: float


@router.get("/hardware", response_model=list[HardwareRun], summary="Hardware runs that an e-stop reaches")
async def hardware_runs(settings: SettingsDep) -> list[dict[str, Any]]:
    entries = await run_in_threadpool(_entries, settings)
    return [{k: e[k] for k in ("pid", "name", "robot", "registered")} for e in entries]
