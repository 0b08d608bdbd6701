"""The operator dashboard: HTML pages at ``/``, ``/datasets``, ... and the static files they load.

``register(app)`` is called once from ``app.main.create_app``; the pages never live under ``/api``.
"""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from app.settings import ROOT


def register(app: FastAPI) -> None:
    """Add the dashboard's pages, its login and ``/static`` (our files) + ``/vendor`` (vendored libraries)."""
    from app.web.routes import login_router, router

    app.include_router(login_router)
    app.include_router(router)
    app.mount("/static", StaticFiles(directory=ROOT / "web" / "static"), name="static")
    app.mount("/vendor", StaticFiles(directory=ROOT / "web" / "vendor"), name="vendor")
