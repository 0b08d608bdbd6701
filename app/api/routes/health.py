"""Liveness and readiness probes."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

router = APIRouter(tags=["health"])


@router.get("/healthz")
def healthz() -> dict[str, str]:
    """Alive: the process answers."""
    return {"status": "ok"}


@router.get("/readyz")
def readyz(request: Request) -> JSONResponse:
    """Ready: every registered readiness check passes (database reachable, schema at head, supervisor alive);
    ``warnings``: what the settings allow but should not (e.g. a short token beyond loopback)."""
    checks: dict[str, Any] = {}
    ok = True
    for name, check in getattr(request.app.state, "readiness_checks", {}).items():
        try:
            checks[name] = check()
        except Exception as exc:
            checks[name] = f"failed: {exc}"
            ok = False
        else:
            ok = ok and checks[name] in (True, "ok")
    settings = getattr(request.app.state, "settings", None)
    warnings = list(getattr(settings, "warnings", []))  # served, but not as it should be (Settings.warnings)
    return JSONResponse(
        {"status": "ok" if ok else "unavailable", "checks": checks, "warnings": warnings},
        status_code=200 if ok else 503,
    )
