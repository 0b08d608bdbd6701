"""The record lists' search (app/api/search.py, docs/api.md "Search") against a real service: every operator,
ordering over pages, nesting (pipeline and sweep children), bad syntax and an injection attempt.

Finished records are inserted through the app's own DB layer (app.db), never queued, so the service's
supervisor leaves them alone; each test's records carry the module's tag and every query is scoped by it."""

from __future__ import annotations

from typing import Any

import httpx
import pytest

from app.api.search import Clause, Field, SearchError, parse_filter, parse_order
from tests.service.conftest import Server

TAG = "search-test"


def _problem(r: httpx.Response, param: str, position: int | None = None) -> str:
    assert r.status_code == 422, (r.status_code, r.text)
    assert r.headers["content-type"].startswith("application/problem+json")
    body = r.json()
    assert body["detail"].startswith(f"query.{param}: "), body
    assert body["errors"][0]["field"] == f"query.{param}"
    if position is not None:
        assert f"at character {position}:" in body["detail"], body
    return str(body["detail"])


@pytest.fixture(scope="module")
def recs(server: Server) -> dict[str, Any]:
    """8 experiments (population 16/48, ITAE 0.5·i, one without ITAE, names run-0..7, one failed), a pipeline
    with 2 of them as children, and a sweep job with 2 trial models and 1 other model."""
    from app.db.base import utcnow
    from app.db.engine import Database
    from app.db.models import Experiment, Job, Model, Pipeline

    db = Database(f"sqlite:///{server.data_dir / 'softmpc.db'}")
    out: dict[str, Any] = {"exp": [], "children": [], "trials": []}
    try:
        with db.write() as s:
            p = Pipeline(name="search pipeline", status="succeeded", preset="smoke", tags=[TAG])
            s.add(p)
            s.flush()
            out["pipeline"] = p.id
            for i in range(8):
                metrics: dict[str, Any] = {"mean_error": 0.1 * (8 - i), "eval.N_sim.mae": float(i)}
                if i != 3:
                    metrics["itae"] = 0.5 * i
                e = Experiment(
                    name=f"Run-{i}", status="failed" if i == 7 else "succeeded", plant="rig" if i % 2 else "analytical",
                    params={"planner": {"planner": "nempc", "population": 16 if i < 4 else 48, "fuse": i % 2 == 0},
                            "reference": {"kind": "sine" if i == 5 else "steps"}, "note": None},
                    metrics=metrics, tags=[TAG, f"group-{i % 3}"], pipeline_id=p.id if i in (1, 2) else None,
                    created_at=utcnow(), finished_at=utcnow(),
                )  # fmt: skip
                s.add(e)
                s.flush()
                out["exp"].append(e.id)
                if i in (1, 2):
                    out["children"].append(e.id)
            job = Job(kind="sweep", status="succeeded", params={"trials": 2}, progress=1.0)
            s.add(job)
            s.flush()
            out["sweep"] = job.id
            for j in range(3):
                trial = j < 2
                m = Model(name=f"search model {j}", status="succeeded", kind="surrogate", job_id=job.id if trial else None,
                          tags=[TAG] + ([f"sweep-job-{job.id}", "trial"] if trial else []),
                          params={"hidden": 16 * (j + 1)}, metrics={"objective": 0.1 * (j + 1)})  # fmt: skip
                s.add(m)
                s.flush()
                out["trials" if trial else "other_model"] = [*out["trials"], m.id] if trial else m.id
    finally:
        db.dispose()
    return out


def _ids(api: httpx.Client, filter_: str, kind: str = "experiments", **params: Any) -> list[int]:
    r = api.get(f"/{kind}", params={"filter": f"tags = '{TAG}' and {filter_}", "limit": 500, **params})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["total"] == len(body["items"])
    return sorted(x["id"] for x in body["items"])


def test_every_operator(api: httpx.Client, recs: dict[str, Any]) -> None:
    e = recs["exp"]
    assert _ids(api, "metrics.itae < 1") == [e[0], e[1]]
    assert _ids(api, "metrics.itae <= 1") == [e[0], e[1], e[2]]
    assert _ids(api, "metrics.itae > 2.5") == [e[6], e[7]]
    assert _ids(api, "metrics.itae >= 2.5") == [e[5], e[6], e[7]]
    assert _ids(api, "metrics.itae = 1.5") == []  # i = 3 has no ITAE: missing never matches
    assert _ids(api, "metrics.itae != 0") == [e[i] for i in (1, 2, 4, 5, 6, 7)]
    assert _ids(api, "metrics.itae is null") == [e[3]]
    assert _ids(api, "metrics.itae is not null and metrics.itae < 0.6") == [e[0], e[1]]
    # the example of the issue, and a metric name with dots
    assert _ids(api, "metrics.itae < 3 and params.planner.population = 48") == [e[4], e[5]]
    assert _ids(api, "metrics.eval.N_sim.mae >= 6") == [e[6], e[7]]
    assert _ids(api, "params.planner.planner = 'nempc' and params.reference.kind != 'steps'") == [e[5]]
    assert _ids(api, "params.planner.fuse = true") == [e[i] for i in (0, 2, 4, 6)]
    assert _ids(api, "params.note is null") == e  # a JSON null is null too
    # strings: like is case-sensitive, ilike is not; % and _ are the wildcards
    assert _ids(api, "attributes.name like 'Run-%'") == e
    assert _ids(api, "attributes.name like 'run-%'") == []
    assert _ids(api, "attributes.name ilike 'run-_'") == e
    assert _ids(api, "attributes.name = 'Run-3'") == [e[3]]
    assert _ids(api, "attributes.status = 'failed'") == [e[7]]
    assert _ids(api, "attributes.status != 'failed' and attributes.plant = 'rig'") == [e[1], e[3], e[5]]
    assert _ids(api, "attributes.created_at > '2000-01-01T00:00:00Z'") == e
    assert _ids(api, "attributes.created_at < '2000-01-01'") == []
    assert _ids(api, "attributes.id >= " + str(e[6])) == [e[6], e[7]]
    # tags: carries / does not carry / any tag matches
    assert _ids(api, "tags = 'group-1'") == [e[1], e[4], e[7]]
    assert _ids(api, "tags != 'group-1'") == [e[i] for i in (0, 2, 3, 5, 6)]
    assert _ids(api, "tags like 'group-%' and tags ilike 'GROUP-2'") == [e[2], e[5]]
    # keywords in any case, == and <> as aliases
    assert _ids(api, "METRICS.itae == 0 AND attributes.name <> 'x'") == [e[0]]


def test_ordering_over_pages_and_the_pagination_contract(api: httpx.Client, recs: dict[str, Any]) -> None:
    e = recs["exp"]
    seen: list[int] = []
    for offset in (0, 3, 6):
        page = api.get("/experiments", params={"filter": f"tags = '{TAG}'", "order_by": "metrics.itae DESC",
                                               "limit": 3, "offset": offset}).json()  # fmt: skip
        assert page["total"] == 8 and page["limit"] == 3 and page["offset"] == offset
        seen += [x["id"] for x in page["items"]]
    assert seen == [e[7], e[6], e[5], e[4], e[2], e[1], e[0], e[3]]  # without ITAE: last in either direction
    asc = api.get("/experiments", params={"filter": f"tags = '{TAG}'", "order_by": "metrics.itae asc"}).json()
    assert [x["id"] for x in asc["items"]] == [e[0], e[1], e[2], e[4], e[5], e[6], e[7], e[3]]
    # several keys: population first (numbers as numbers), then the name descending
    two = api.get("/experiments", params={"filter": f"tags = '{TAG}'",
                                          "order_by": "params.planner.population DESC, attributes.name DESC"}).json()  # fmt: skip
    assert [x["id"] for x in two["items"]] == [e[i] for i in (7, 6, 5, 4, 3, 2, 1, 0)]
    for bad, pos in (("metrics.itae UP", 14), ("nope.x", 1), ("metrics.itae,", 14), ("tags", 1)):
        _problem(api.get("/experiments", params={"order_by": bad}), "order_by", pos)


def test_nesting_pipeline_and_sweep_children(api: httpx.Client, recs: dict[str, Any]) -> None:
    e = recs["exp"]
    assert _ids(api, f"attributes.pipeline_id = {recs['pipeline']}") == recs["children"]
    top = _ids(api, "attributes.pipeline_id is null")
    assert top == [i for i in e if i not in recs["children"]]
    pipe = api.get(f"/pipelines/{recs['pipeline']}").json()
    assert sorted(pipe["children"]["experiments"]) == recs["children"]
    assert _ids(api, f"attributes.sweep_id = {recs['sweep']}", kind="models") == recs["trials"]
    assert _ids(api, "attributes.sweep_id is null", kind="models") == [recs["other_model"]]
    assert _ids(api, "attributes.kind = 'surrogate' and params.hidden > 16", kind="models") == [
        recs["trials"][1],
        recs["other_model"],
    ]
    # an attribute of another record type is unknown here
    _problem(api.get("/experiments", params={"filter": "attributes.sweep_id = 1"}), "filter", 1)


@pytest.mark.parametrize(
    ("text", "position"),
    [
        ("metrics.itae <", 15),
        ("metrics.itae 1", 14),
        ("metrics.itae < 'low'", 16),
        ("metrics.itae < 1 or metrics.itae > 2", 18),
        ("metrics.itae < 1 and", 21),
        ("foo.bar = 1", 1),
        ("metrics.itea < 1", 1),  # no experiment has that metric: a typo
        ("attributes.password = 'x'", 1),
        ("attributes.status = 'done'", 21),
        ("attributes.created_at > 'yesterday'", 25),
        ("attributes.name like 3", 22),
        ("tags < 'a'", 8),
        ("params.planner.population = 48 )", 32),
        ("metrics.itae < 1e999", 16),
    ],
)
def test_bad_syntax_or_unknown_fields_name_filter_and_the_position(
    api: httpx.Client, recs: dict[str, Any], text: str, position: int
) -> None:
    _problem(api.get("/experiments", params={"filter": text}), "filter", position)


def test_an_injection_attempt_returns_nothing_extra(api: httpx.Client, recs: dict[str, Any]) -> None:
    before = api.get("/experiments", params={"limit": 500}).json()["total"]
    # quotes cannot be escaped out of: the whole text is one bound value
    assert _ids(api, "attributes.name = \"x' or '1'='1\"") == []
    assert _ids(api, "attributes.name like \"%' or name like '%\"") == []
    for text in ("attributes.name = 'x' or 1=1", "attributes.name = '' or '1'='1'", "params.x = 1; DROP TABLE experiments",
                 "attributes.name = 'a' -- comment", "params.`a\"b` = 1", "metrics.itae < 1) UNION SELECT * FROM jobs --"):  # fmt: skip
        _problem(api.get("/experiments", params={"filter": text}), "filter")
    # a JSON path cannot be steered either: a key with quotes or brackets is refused by the tokenizer
    _problem(api.get("/experiments", params={"filter": "params.a[0] = 1"}), "filter")
    assert api.get("/experiments", params={"limit": 500}).json()["total"] == before


def test_the_parser_builds_an_ast_with_positions() -> None:
    clauses = parse_filter("metrics.itae < 1 and params.planner.population = 48 and tags ilike 'Pa%'")
    assert clauses == [
        Clause(Field("metrics", ("itae",), 1), "<", 1, 1, 16),
        Clause(Field("params", ("planner", "population"), 22), "=", 48, 22, 50),
        Clause(Field("tags", (), 57), "ilike", "Pa%", 57, 68),
    ]
    assert parse_filter("   ") == []
    assert parse_filter("metrics.`my metric` >= -2.5e-3")[0].field.path == ("my metric",)
    assert [(k.field.text, k.descending) for k in parse_order("metrics.itae, attributes.name DESC")] == [
        ("metrics.itae", False),
        ("attributes.name", True),
    ]
    with pytest.raises(SearchError) as err:
        parse_filter("metrics.itae ~ 1")
    assert err.value.pos == 14
