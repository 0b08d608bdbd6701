"""Errors as ``application/problem+json`` (RFC 9457) naming the field; strict JSON bodies (no NaN/Infinity).

Every 4xx the API sends has the shape of :class:`Problem`; ``errors`` lists each invalid field as a dotted path
(``body.runs``, ``query.limit``). Unexpected exceptions become a 500 problem without internals (and are logged) —
the tests assert none happens.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Callable, Coroutine
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.routing import APIRoute
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

log = logging.getLogger("softmpc.api")
PROBLEM = "application/problem+json"
#: Largest request body the API accepts (bytes); bigger ones get 413.
MAX_BODY_BYTES = 1_000_000


class FieldError(BaseModel):
    field: str = Field(description="Dotted location, e.g. body.runs or query.limit")
    message: str
    type: str = ""


class Problem(BaseModel):
    """An error (RFC 9457 problem details)."""

    type: str = "about:blank"
    title: str
    status: int
    detail: str = ""
    instance: str = ""
    errors: list[FieldError] = Field(default_factory=list)


class ProblemResponse(Response):
    media_type = PROBLEM

    def render(self, content: Any) -> bytes:
        return json.dumps(content, separators=(",", ":")).encode()


def problem(status: int, detail: str, *, instance: str = "", errors: list[FieldError] | None = None,
            headers: dict[str, str] | None = None) -> ProblemResponse:  # fmt: skip
    body = Problem(
        title=HTTPStatus(status).phrase, status=status, detail=detail, instance=instance, errors=errors or []
    )
    return ProblemResponse(body.model_dump(), status_code=status, headers=headers)


class ApiError(Exception):
    """Raise from a route for a 4xx problem; ``field`` names the offending input."""

    def __init__(
        self, status: int, detail: str, *, field: str | None = None, headers: dict[str, str] | None = None
    ) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.field = field
        self.headers = headers


#: Fields holding a tagged union (the experiment spec's): pydantic puts the member's tag after them in a location.
_UNION_FIELDS = {"plant", "model", "planner", "reference", "transport"}
#: pydantic's own names of union members without a tag (``float | tuple``) and of validator wrappers.
_INTERNAL = re.compile(r"^(constrained-|function-|tuple\[|list\[|dict\[|(int|float|str|bool)$)")


def field_path(loc: tuple[Any, ...] | list[Any]) -> str:
    """The dotted location of a field as a client wrote it: ``body.plant.stiffness_scale``, without the tag of
    the union member pydantic chose (``body.plant.rig.stiffness_scale``) or its internal member names."""
    parts = [str(p) for p in loc]
    out: list[str] = []
    for i, p in enumerate(parts):
        if _INTERNAL.match(p):
            continue
        after_union = i > 0 and (parts[i - 1] in _UNION_FIELDS or (i > 1 and parts[i - 2] == "controllers"))
        if after_union and i + 1 < len(parts) and not p.isdigit():
            continue  # the tag of the member: the field path goes on after it
        out.append(p)
    return ".".join(out)


#: A validator's message that starts by naming its field: ``"runs: required unless preset is given"``.
_NAMED = re.compile(r"^([A-Za-z_]\w*(?:(?:\.[A-Za-z_]\w*)|(?:\[\d+\]))*): (.+)$", re.S)


def named_field(loc: tuple[Any, ...] | list[Any], message: str) -> tuple[tuple[Any, ...], str]:
    """The location and message of a ValueError raised by a (model) validator whose message starts with the
    field it is about: loc ``("body",)`` + ``"runs: must be ..."`` → ``("body", "runs")``, ``"must be ..."``.
    A prefix that repeats the location's last part is not doubled (``rig.overrides`` + ``"overrides.x: ..."``
    → ``rig.overrides.x``)."""
    m = _NAMED.match(message)
    if not m:
        return tuple(loc), message
    parts: list[Any] = [
        int(p[1:-1]) if p.startswith("[") else p for p in re.findall(r"[A-Za-z_]\w*|\[\d+\]", m.group(1))
    ]
    loc = tuple(loc)
    if loc and parts and str(loc[-1]) == parts[0]:
        parts = parts[1:]
    return loc + tuple(parts), m.group(2)


def _validation_errors(exc: RequestValidationError) -> list[FieldError]:
    out = []
    for err in exc.errors():
        msg = str(err.get("msg", "invalid"))
        loc = tuple(err.get("loc", ()))
        ctx_err = (err.get("ctx") or {}).get("error")
        if err.get("type") == "json_invalid" and ctx_err:
            msg = f"{msg}: {ctx_err}"
        elif err.get("type") == "value_error" and ctx_err is not None:
            loc, msg = named_field(loc, str(ctx_err))
        out.append(FieldError(field=field_path(loc), message=msg, type=str(err.get("type", ""))))
    return out


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> Response:
        errors = _validation_errors(exc)
        detail = "; ".join(f"{e.field}: {e.message}" for e in errors[:5]) or "invalid request"
        return problem(422, detail, instance=request.url.path, errors=errors)

    @app.exception_handler(ApiError)
    async def _api(request: Request, exc: ApiError) -> Response:
        errors = [FieldError(field=exc.field, message=exc.detail)] if exc.field else []
        detail = f"{exc.field}: {exc.detail}" if exc.field else exc.detail
        return problem(exc.status, detail, instance=request.url.path, errors=errors, headers=exc.headers)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> Response:
        headers = dict(exc.headers) if exc.headers else None
        return problem(exc.status_code, str(exc.detail), instance=request.url.path, headers=headers)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> Response:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return problem(500, "internal error (logged)", instance=request.url.path)


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not allowed in JSON (numbers must be finite)")


class StrictJSONRequest(Request):
    """A request whose JSON body may not contain NaN / Infinity (Python's json accepts them by default)."""

    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            body = await self.body()
            try:
                self._json = json.loads(body, parse_constant=_reject_constant)
            except ValueError as exc:
                if isinstance(exc, json.JSONDecodeError):
                    raise
                raise json.JSONDecodeError(str(exc), body.decode("utf-8", "replace"), 0) from exc
        return self._json


class StrictJSONRoute(APIRoute):
    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def strict_handler(request: Request) -> Response:
            return await handler(StrictJSONRequest(request.scope, request.receive))

        return strict_handler


#: OpenAPI entries for the problem responses every /api/v1 route may give.
PROBLEM_RESPONSES: dict[int | str, dict[str, Any]] = {
    code: {"model": Problem, "description": HTTPStatus(code).phrase}
    for code in (400, 401, 403, 404, 409, 413, 415, 421, 422, 429)
}


def problem_openapi(app: FastAPI) -> Callable[[], dict[str, Any]]:
    """An ``app.openapi`` that documents error bodies as application/problem+json (what they are)."""
    base = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema:
            return app.openapi_schema
        schema = base()
        problem_ref = {"$ref": "#/components/schemas/Problem"}
        schema.setdefault("components", {}).setdefault("schemas", {}).setdefault(
            "Problem", Problem.model_json_schema(ref_template="#/components/schemas/{model}")
        )
        for name, sub in (
            Problem.model_json_schema(ref_template="#/components/schemas/{model}").get("$defs", {}).items()
        ):
            schema["components"]["schemas"].setdefault(name, sub)
        schema["components"]["schemas"].get("Problem", {}).pop("$defs", None)
        # The error handlers are app-wide, so every route's errors (ours and other areas') are problems.
        for path in schema.get("paths", {}).values():
            for op in path.values():
                if not isinstance(op, dict):
                    continue
                for code, resp in op.get("responses", {}).items():
                    content = resp.get("content") or {}
                    if code.isdigit() and int(code) >= 400 and "application/json" in content:
                        body = content.pop("application/json")
                        if body.get("schema", {}).get("$ref", "").endswith("/HTTPValidationError"):
                            body = {"schema": problem_ref}
                        content[PROBLEM] = body
        app.openapi_schema = schema
        return schema

    return openapi


def api_router(**kwargs: Any) -> Any:
    """An APIRouter for /api/v1 routes: strict JSON bodies (the body size is bounded by BodyLimit)."""
    from fastapi import APIRouter

    return APIRouter(route_class=StrictJSONRoute, **kwargs)


class BodyLimit:
    """ASGI middleware: request bodies under ``prefix`` larger than ``limit`` bytes get a 413 problem, by the
    Content-Length header up front or, for a chunked body, counted while it is read: the body is read (at most
    ``limit`` bytes) before the route runs, so that no route's own parsing can turn the refusal into a 400."""

    def __init__(self, app: Any, limit: int = MAX_BODY_BYTES, prefix: str = "/api/") -> None:
        self.app, self.limit, self.prefix = app, limit, prefix

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or not scope.get("path", "").startswith(self.prefix):
            await self.app(scope, receive, send)
            return
        detail = f"request body larger than {self.limit} bytes"
        for key, value in scope.get("headers", []):
            if key == b"content-length":
                try:
                    too_big = int(value) > self.limit
                except ValueError:
                    too_big = False
                if too_big:
                    await problem(413, detail, instance=scope["path"])(scope, receive, send)
                    return
        chunks: list[bytes] = []
        size = 0
        pending: list[Any] = []
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client went away: let the app see it
                pending.append(message)
                break
            body = message.get("body", b"")
            size += len(body)
            if size > self.limit:
                await problem(413, detail, instance=scope["path"])(scope, receive, send)
                return
            chunks.append(body)
            if not message.get("more_body", False):
                break
        replay = [{"type": "http.request", "body": b"".join(chunks), "more_body": False}, *pending]

        async def replay_receive() -> Any:
            if replay:
                return replay.pop(0)
            return await receive()

        await self.app(scope, replay_receive, send)
