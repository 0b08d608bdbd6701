"""The runs table and compare (#18, "beyond the fixes") in a real browser against a real ``softmpc serve``.

More than a page of records (60 finished experiments, a reproduce pipeline with 3 experiments and 2 models,
a failed run) are written through the app's own DB layer (app.db); the compare test runs two real experiment
jobs through the API."""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import pytest

from tests.browser.conftest import Service, Watched, wait_ready

pytestmark = pytest.mark.browser

TAG = "runs-table"
POPULATIONS = (16, 32, 48, 64)


def _spec(population: int, horizon: int = 3) -> dict[str, Any]:
    return {
        "plant": {"plant": "rig"},
        "model": {"kind": "analytical"},
        "planner": {"planner": "nempc", "population": population, "horizon": horizon},
        "reference": {"kind": "steps", "targets": [[0.3, -0.2]], "hold_s": 0.3},
    }


@pytest.fixture(scope="module")
def seeded(service: Service) -> dict[str, Any]:
    """60 succeeded experiments (population cycling 16..64, ITAE 0.05·(i+1)), a failed one, and a pipeline with
    3 experiments and 2 models (its children), all tagged ``runs-table``. Inserted finished (never queued), so
    the supervisor leaves them alone."""
    from app.db.base import utcnow
    from app.db.engine import Database
    from app.db.models import Experiment, Model, Pipeline

    db = Database(f"sqlite:///{service.data_dir / 'softmpc.db'}")
    out: dict[str, Any] = {"experiments": {}, "children": []}
    try:
        with db.write() as s:
            for i in range(60):
                pop = POPULATIONS[i % 4]
                e = Experiment(name=f"rt-{i:02d}", status="succeeded", plant="rig", params=_spec(pop), tags=[TAG],
                               metrics={"itae": round(0.05 * (i + 1), 4), "mean_error": 0.01 * (60 - i)},
                               seed=i, origin="cli", created_at=utcnow(), started_at=utcnow(),
                               finished_at=utcnow())  # fmt: skip
                s.add(e)
                s.flush()
                out["experiments"][e.id] = {"population": pop, "itae": e.metrics["itae"]}
            failed = Experiment(name="rt-failed", status="failed", plant="rig", params=_spec(48), tags=[TAG],
                                error="diverged", created_at=utcnow(), finished_at=utcnow())  # fmt: skip
            s.add(failed)
            p = Pipeline(name="rt-pipeline", status="succeeded", preset="smoke", params={"preset": "smoke"},
                         tags=[TAG], created_at=utcnow(), finished_at=utcnow())  # fmt: skip
            s.add(p)
            s.flush()
            for j in range(3):
                c = Experiment(name=f"rt-child-{j}", status="succeeded", plant="rig", params=_spec(400),
                               metrics={"itae": 9.0 + j}, tags=[TAG], pipeline_id=p.id,
                               created_at=utcnow(), finished_at=utcnow())  # fmt: skip
                s.add(c)
                s.flush()
                out["children"].append(c.id)
            for j in range(2):
                s.add(Model(name=f"rt-model-{j}", status="succeeded", kind="surrogate", tags=[TAG],
                            pipeline_id=p.id, params={"kind": "surrogate", "preset": "smoke"},
                            created_at=utcnow(), finished_at=utcnow()))  # fmt: skip
            out["failed"] = failed.id
            out["pipeline"] = p.id
    finally:
        db.dispose()
    return out


def _column(pg: Any, field: str) -> list[str]:
    return [
        t.strip()
        for t in pg.locator(
            f'#list tbody tr:not(.child):not(.group-row) td[data-field="{field}"]'
        ).all_inner_texts()
    ]


def test_choose_a_column_sort_search_and_expand_a_pipeline(
    service: Service, page: Watched, seeded: dict[str, Any], shots: Path
) -> None:
    pg = page.page
    pg.goto(f"/experiments?tag={TAG}")
    wait_ready(pg)
    pg.locator("#list table").wait_for()
    assert (
        pg.locator("#pager-text").inner_text().endswith("of 61")
    )  # 60 + the failed one; the pipeline's nested
    # choose a parameter column (offered from the listed records' flattened spec)
    pg.locator("#columns summary").click()
    box = pg.locator('#column-list input[value="params.planner.population"]')
    box.wait_for()
    box.check()
    head = pg.locator('#list th[data-field="params.planner.population"]')
    head.wait_for()
    pg.reload()  # remembered in this browser (localStorage)
    wait_ready(pg)
    head.wait_for()
    # sort by it: over every page, numbers as numbers, both directions
    head.locator("button").click()
    pg.wait_for_url(re.compile(r"order_by=params.planner.population\+ASC"))
    pg.wait_for_function(
        "() => document.querySelector('#list th[data-field=\"params.planner.population\"]')?.getAttribute('aria-sort') === 'ascending'"
    )
    pops = [int(x) for x in _column(pg, "params.planner.population")]
    assert pops == [16] * 15 + [32] * 10  # 15 of each population over 3 pages
    pg.locator('#list th[data-field="params.planner.population"] button').click()
    pg.wait_for_function(
        "() => document.querySelector('#list th[data-field=\"params.planner.population\"]')?.getAttribute('aria-sort') === 'descending'"
    )
    assert [int(x) for x in _column(pg, "params.planner.population")] == [64] * 15 + [48] * 10
    pg.locator('#list th[data-field="metrics.itae"] button').click()
    pg.wait_for_function(
        "() => document.querySelector('#list th[data-field=\"metrics.itae\"]')?.getAttribute('aria-sort') === 'ascending'"
    )
    itaes = [float(x) for x in _column(pg, "metrics.itae")]
    assert itaes == sorted(itaes) and itaes[0] == pytest.approx(0.05) and len(itaes) == 25
    # a search over them, answered by the server
    pg.fill("#search", "metrics.itae < 1 and params.planner.population = 48")
    pg.locator('#filters button[type="submit"]').click()
    pg.wait_for_function(
        "() => document.querySelector('#pager-text') === null && document.querySelectorAll('#list tbody tr:not(.group-row)').length > 0"
    )
    want = sorted(
        v["itae"] for v in seeded["experiments"].values() if v["itae"] < 1 and v["population"] == 48
    )
    assert [float(x) for x in _column(pg, "metrics.itae")] == want
    assert set(_column(pg, "params.planner.population")) == {"48"}
    assert "filter=" in pg.url
    # a typo is answered at the search box, naming where
    pg.fill("#search", "metrics.itae <")
    pg.locator('#filters button[type="submit"]').click()
    err = pg.locator("#search-error")
    err.wait_for()
    assert "character 15" in err.inner_text()
    # the pipeline's experiments are nested under its row
    pg.fill("#search", "")
    pg.locator('#filters button[type="submit"]').click()
    group = pg.locator(f'#list tr[data-group="pipeline:{seeded["pipeline"]}"]')
    group.wait_for()
    assert "3 experiments" in group.inner_text()
    assert pg.locator("#list tr.child").count() == 0
    group.locator("button.expand").click()
    pg.locator("#list tr.child").first.wait_for()
    kids = [int(x) for x in pg.locator("#list tr.child").evaluate_all("rs => rs.map(r => r.dataset.id)")]
    assert sorted(kids) == sorted(seeded["children"])
    assert group.locator("button.expand").get_attribute("aria-expanded") == "true"
    pg.screenshot(path=str(shots / "runs-table.png"), full_page=True)
    # models: the pipeline's models nested the same way
    pg.goto(f"/models?tag={TAG}")
    wait_ready(pg)
    mgroup = pg.locator(f'#list tr[data-group="pipeline:{seeded["pipeline"]}"]')
    mgroup.wait_for()
    assert "2 models" in mgroup.inner_text()
    assert page.problems(allow=frozenset({422})) == []


def _wait(service: Service, path: str, timeout: float = 600.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while True:
        rec = service.api("GET", path).json()
        if rec["status"] in ("succeeded", "failed", "cancelled", "lost"):
            return rec
        assert time.monotonic() < deadline, rec
        time.sleep(0.5)


def test_compare_two_real_runs_highlights_the_differing_parameter(
    service: Service, page: Watched, seeded: dict[str, Any], shots: Path
) -> None:
    ids = []
    for pop in (16, 32):
        r = service.api("POST", "/api/v1/experiments", json={**_spec(pop), "name": f"rt-compare-{pop}",
                                                             "tags": ["rt-compare"]})  # fmt: skip
        assert r.status_code == 202, r.text
        ids.append(r.json()["id"])
    for i in ids:
        assert _wait(service, f"/api/v1/experiments/{i}")["status"] == "succeeded"
    pg = page.page
    pg.goto("/compare")
    wait_ready(pg)
    pg.fill("#pick-search", "rt-compare")
    pg.keyboard.press("Enter")
    pg.wait_for_function("() => document.querySelectorAll('#pick-list label').length === 2")
    for i in ids:
        pg.locator(f'#pick-list input[value="{i}"]').check()
    pg.locator('#pick button[type="submit"]').click()
    row = pg.locator('#params-table tr[data-field="params.planner.population"]')
    row.wait_for()
    assert "differs" in (row.get_attribute("class") or "")
    same = pg.locator('#params-table tr[data-field="params.planner.horizon"]')
    assert "differs" not in (same.get_attribute("class") or "")
    assert pg.locator("#scatter circle.run-dot").count() == 2
    pg.locator("#parcoords path.run-line").first.wait_for()
    assert pg.locator("#parcoords path.run-line").count() == 2
    pg.locator("#cmp-history canvas").first.wait_for()  # the tracking-error histories, overlaid
    color = pg.locator(f'#scatter circle[data-id="{ids[0]}"]').get_attribute("fill")
    pg.select_option("#scatter-x", "params.planner.population")
    assert pg.locator(f'#scatter circle[data-id="{ids[0]}"]').get_attribute("fill") == color
    pg.screenshot(path=str(shots / "compare-runs.png"), full_page=True)
    # the same run alone keeps its colour
    pg.goto(f"/compare?experiments={ids[0]}")
    wait_ready(pg)
    pg.locator(f'#scatter circle[data-id="{ids[0]}"]').wait_for()
    assert pg.locator(f'#scatter circle[data-id="{ids[0]}"]').get_attribute("fill") == color
    # failed runs are hidden from the picker unless asked for
    pg.fill("#pick-search", "rt-failed")
    pg.keyboard.press("Enter")
    pg.locator("#pick-list p").wait_for()
    assert pg.locator(f'#pick-list input[value="{seeded["failed"]}"]').count() == 0
    pg.locator("#pick-failed").check()
    pg.locator(f'#pick-list input[value="{seeded["failed"]}"]').wait_for()
    assert page.problems() == []
