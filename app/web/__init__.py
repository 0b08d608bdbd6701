"""The operator dashboard: HTML pages at ``/``, ``/datasets``, ... and the static files they load.

``register(app)`` is called once from ``app.main.create_app``; the pages never live under ``/api``.
"""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

from app.settings import ROOT

#: Swagger UI, vendored from npm's swagger-ui-dist (web/vendor/README.md): /docs works offline.
SWAGGER_JS = "/vendor/swagger-ui/swagger-ui-bundle.js"
SWAGGER_CSS = "/vendor/swagger-ui/swagger-ui.css"


def register(app: FastAPI) -> None:
    """Add the dashboard's pages, its login and ``/static`` (our files) + ``/vendor`` (vendored libraries).

    FastAPI's own ``/docs`` and ``/redoc`` load their scripts from a CDN (blank offline): they are replaced by
    ``/docs`` on the vendored Swagger UI, and ``/redoc`` redirects there.
    """
    from app.web.routes import login_router, router

    _vendored_docs(app)
    app.include_router(login_router)
    app.include_router(router)
    app.mount("/static", StaticFiles(directory=ROOT / "web" / "static"), name="static")
    app.mount("/vendor", StaticFiles(directory=ROOT / "web" / "vendor"), name="vendor")


def _vendored_docs(app: FastAPI) -> None:
    docs_url = app.docs_url or "/docs"
    drop = {docs_url, app.redoc_url}
    app.router.routes[:] = [r for r in app.router.routes if getattr(r, "path", None) not in drop]
    openapi_url = app.openapi_url or "/openapi.json"

    async def docs(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return get_swagger_ui_html(
            openapi_url=root + openapi_url,
            title=f"{app.title} · REST API",
            swagger_js_url=root + SWAGGER_JS,
            swagger_css_url=root + SWAGGER_CSS,
            swagger_favicon_url=root + "/static/favicon.svg",
            swagger_ui_parameters=app.swagger_ui_parameters,
        )

    async def redoc() -> RedirectResponse:
        return RedirectResponse(docs_url, status_code=307)

    app.add_api_route(docs_url, docs, methods=["GET"], include_in_schema=False)
    if app.redoc_url:
        app.add_api_route(app.redoc_url, redoc, methods=["GET"], include_in_schema=False)
