"""The dashboard's form generator and login helpers, without a browser."""

from __future__ import annotations

import tempfile
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from app.web.auth import safe_next
from app.web.forms import Field, factory_defaults, fields_from_schema, label_for, request_schema


def _by_name(fields: list[Field]) -> dict[str, Field]:
    out: dict[str, Field] = {}
    for f in fields:
        out[f.name] = f
        out.update(_by_name(f.children))
    return out


@pytest.fixture(scope="module")
def openapi() -> dict[str, Any]:
    app = create_app(Settings(data_dir=tempfile.mkdtemp(), live=False))
    return app.openapi()


def test_number_bounds_become_html_constraints() -> None:
    schema = {
        "type": "object",
        "required": ["runs"],
        "properties": {
            "runs": {"type": "integer", "minimum": 1, "maximum": 1000},
            "count": {"type": "integer", "exclusiveMinimum": 0, "exclusiveMaximum": 10},
            "frac": {"type": "number", "exclusiveMinimum": 0.0, "maximum": 1.0, "default": 0.2},
            "maybe": {"anyOf": [{"type": "number", "minimum": 2.0}, {"type": "null"}]},
        },
    }
    f = _by_name(fields_from_schema({}, schema))
    assert (f["runs"].kind, f["runs"].min, f["runs"].max, f["runs"].required) == ("integer", 1, 1000, True)
    # An exclusive integer bound is the inclusive one a step in; a float's stays exclusive (checked by JS).
    assert (f["count"].min, f["count"].max) == (1, 9)
    assert (f["frac"].xmin, f["frac"].max, f["frac"].default_text) == (0.0, 1.0, "0.2")
    assert f["frac"].constraint_text == "0 (excl.) – 1"
    assert (f["maybe"].kind, f["maybe"].nullable, f["maybe"].min) == ("number", True, 2.0)


def test_labels_are_the_record_fields_last_and_read_like_words() -> None:
    schema = {
        "type": "object",
        "properties": {
            "name": {"type": "string", "title": "Name"},
            "duration_s": {"type": "number", "title": "Duration S"},
            "model_id": {"type": "integer", "title": "Model Id"},
        },
    }
    names = [f.name for f in fields_from_schema({}, schema)]
    assert names == ["duration_s", "model_id", "name"]
    assert label_for("duration_s", "Duration S") == "Duration (s)"
    assert label_for("model_id", "Model Id") == "Model ID"
    assert label_for("population", "Candidates per generation") == "Candidates per generation"


def test_the_experiment_form_comes_from_the_api_schema(openapi: dict[str, Any]) -> None:
    schema = request_schema(openapi, "/api/v1/experiments")
    assert schema is not None
    f = _by_name(fields_from_schema(openapi, schema, defaults=factory_defaults("experiment")))
    nempc = openapi["components"]["schemas"]["NEMPCConfig"]["properties"]
    # The planner is a union keyed by "planner" (inferred from each variant's constant): NEMPC by default.
    planner = f["planner"]
    assert planner.kind == "variant" and planner.discriminator == "planner" and planner.default == "nempc"
    g = {c.name: c for c in planner.children[planner.options.index("nempc")].children}
    assert g["planner.population"].default == nempc["population"]["default"]
    assert g["planner.q"].kind == "list" and g["planner.q"].default == list(nempc["q"]["default"])
    ref = f["reference"]
    assert ref.kind == "variant" and ref.discriminator == "kind"
    assert set(ref.options) >= {"steps", "random_steps", "sine", "ramp"}
    # The request model's default_factory (not in the JSON schema) picks the variant shown first.
    from app.api.schemas import ExperimentCreate

    assert ref.default == ExperimentCreate().reference.kind
    # Same-named fields of different variants get distinct DOM ids.
    ids = [c.dom_id for g in ref.children for c in g.children]
    assert len(ids) == len(set(ids))
    assert f["plant"].kind == "variant" and f["plant"].default == "rig"
    assert f["tags"].kind == "list"


def test_a_missing_route_gives_no_form(openapi: dict[str, Any]) -> None:
    assert request_schema(openapi, "/api/v1/nothing") is None


@pytest.mark.parametrize(
    ("target", "expected"),
    [
        ("/datasets?status=failed", "/datasets?status=failed"),
        ("//evil.example/x", "/"),
        ("https://evil.example/", "/"),
        ("/\\evil", "/"),
        ("", "/"),
        (None, "/"),
    ],
)
def test_login_only_returns_to_this_site(target: str | None, expected: str) -> None:
    assert safe_next(target) == expected


def test_pages_need_the_token_when_one_is_configured() -> None:
    app = create_app(Settings(data_dir=tempfile.mkdtemp(), live=False, api_token="t0ken"))
    client = TestClient(app, base_url="http://127.0.0.1")
    r = client.get("/experiments?status=failed", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/login?next=/experiments%3Fstatus%3Dfailed"
    assert (
        client.post("/login", data={"token": "nope", "next": "/"}, follow_redirects=False).status_code == 401
    )
    r = client.post("/login", data={"token": "t0ken", "next": "/experiments"}, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/experiments"
    assert "HttpOnly" in r.headers["set-cookie"] and "SameSite=strict" in r.headers["set-cookie"]
    page = client.get("/experiments")
    assert page.status_code == 200
    assert "default-src 'self'" in page.headers["content-security-policy"]
