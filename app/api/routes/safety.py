"""The e-stop: ``POST /api/v1/estop`` vents every hardware run on this machine; ``GET /api/v1/hardware`` lists them.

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

from fastapi import Depends
from pydantic import BaseModel, Field
from starlette.concurrency import run_in_threadpool

from app.api.deps import SettingsDep, require_token
from app.api.errors import PROBLEM_RESPONSES, api_router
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


class EstopResult(BaseModel):
    t: float = Field(description="Server time of the e-stop (epoch s)")
    runs: list[EstopDelivery]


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


@router.post("/estop", response_model=EstopResult, summary="E-stop every hardware run")
async def estop(settings: SettingsDep, body: EstopRequest | None = None) -> dict[str, Any]:
    """Vent every registered robot to its safe pressure and stop its run (each within one control period)."""
    reason = (body or EstopRequest()).reason
    t = time.time()
    reports = await run_in_threadpool(_estop_all, settings, reason)
    return {"t": t, "runs": reports}


class HardwareRun(BaseModel):
    pid: int
    name: str
    robot: dict[str, Any]
    registered: float


@router.get("/hardware", response_model=list[HardwareRun], summary="Hardware runs that an e-stop reaches")
async def hardware_runs(settings: SettingsDep) -> list[dict[str, Any]]:
    entries = await run_in_threadpool(_entries, settings)
    return [{k: e[k] for k in ("pid", "name", "robot", "registered")} for e in entries]
