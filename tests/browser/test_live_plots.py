"""The experiment page's live plots beside the 3D view (issue 18 "Live", issue 14 item 5) and the runs table's
natural name order, in Debian's Chromium against a real ``softmpc serve`` with real worker processes.

A simulated experiment (analytical plant and model, NEMPC population 16, two 60 s steps) is paced to 1× through
the REST control so that it runs while the page watches: the plots of the applied plan's cost, the inputs and the
planner timing fill from the worker's live frames (``GET /api/v1/experiments/{id}/live``), the number of points
grows between two reads, the timing is in words; the page's Cancel ends the run and the plots stop updating.
Screenshot: test-artifacts/dashboard/live-plots.png."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from tests.browser.conftest import Service, Watched, wait_ready
from tests.service.conftest import wait_for

pytestmark = pytest.mark.browser

#: Lasts (paced to 1×) until the test cancels it.
LONG: dict[str, Any] = {
    "name": "live plots run",
    "plant": {"plant": "analytical"},
    "model": {"kind": "analytical"},
    "planner": {"planner": "nempc", "population": 16, "control_dt": 0.02, "seed": 3},
    "reference": {"kind": "steps", "targets": [[0.3, -0.2], [-0.2, 0.3]], "hold_s": 60.0},
    "seed": 5,
}
#: Bounds on waiting (a loaded 2-core machine: a worker's start and a browser action can take tens of seconds).
WAIT_S = 240.0


def _attr(pg: Any, name: str) -> int:
    return int(pg.locator("#live-plots").get_attribute(name) or 0)


def test_live_cost_inputs_and_timing_plots_fill_while_the_run_goes_and_stop_when_it_ends(
    service: Service, page: Watched, shots: Path
) -> None:
    r = service.api("POST", "/api/v1/experiments", json=LONG)
    assert r.status_code == 202, r.text
    exp, job = r.json()["id"], r.json()["job_id"]
    try:
        wait_for(
            lambda: (
                (s := service.api("GET", f"/api/v1/experiments/{exp}/control")).status_code == 200
                and s.json().get("planner")
            ),
            WAIT_S,
            "the run's control channel",
        )
        paced = service.api("POST", f"/api/v1/experiments/{exp}/control", json={"realtime_factor": 1.0})
        assert paced.status_code == 200, paced.text

        pg = page.page
        pg.set_default_timeout(WAIT_S * 1000)
        pg.goto(f"/experiments/{exp}")
        wait_ready(pg)
        pg.locator("#live").wait_for(state="visible")
        plots = pg.locator("#live-plots")
        plots.wait_for(state="visible")
        # beside the 3D view: the plots' column starts right of the iframe at a laptop's width
        frame_box = pg.locator("#live-frame").bounding_box()
        plots_box = plots.bounding_box()
        assert frame_box and plots_box and plots_box["x"] >= frame_box["x"] + frame_box["width"] - 1

        pg.wait_for_function("() => Number(document.querySelector('#live-plots').dataset.rows) >= 5")
        titles = pg.locator("#live-plots .plot h3").all_inner_texts()
        assert titles == [
            "Predicted cost of the applied plan",
            "Commanded inputs (kPa)",
            "Controller compute (ms), deadline misses marked",
            "Plan age (control periods)",
        ]
        assert pg.locator("#live-plots .plot canvas").count() >= 4
        # the series are the worker's: p1..p4 named in the inputs' legend
        legend = pg.locator("#live-plots .plot").nth(1).inner_text()
        assert all(f"p{k}" in legend for k in (1, 2, 3, 4))
        first_seq, first_points = (
            _attr(pg, "data-seq"),
            int(pg.locator("#live-plots .plot").first.get_attribute("data-points") or 0),
        )
        assert first_points >= 5
        # it keeps updating: newer frames arrive between two reads
        pg.wait_for_function(
            f"() => Number(document.querySelector('#live-plots').dataset.seq) >= {first_seq + 5}"
        )
        timing = pg.locator("#live-timing")
        text = timing.inner_text()
        assert "so far" in text and "deadline miss" in text, text
        assert "plan age p99" in text and "periods" in text, text
        assert "controller step" in text and "against a 20 ms period" in text, text
        pg.screenshot(path=str(shots / "live-plots.png"), full_page=False)

        # the operator cancels on the page: the stream ends, the polling stops, the live section goes
        pg.locator("#cancel").click()
        wait_for(
            lambda: service.api("GET", f"/api/v1/jobs/{job}").json()["status"] == "cancelled",
            WAIT_S,
            "the run to be cancelled",
        )
        pg.wait_for_function(
            "() => ['cancelled', 'finished'].includes(document.querySelector('#live-plots').dataset.state)"
        )
        pg.locator("#live").wait_for(state="hidden")
        seq_end = _attr(pg, "data-seq")
        pg.wait_for_timeout(2000)
        assert _attr(pg, "data-seq") == seq_end  # no more frames, no more polling results
        assert "the run cancelled" in timing.inner_text() or "the run finished" in timing.inner_text()
    finally:
        service.api("POST", f"/api/v1/jobs/{job}/cancel")
    assert page.problems() == []


def test_the_runs_table_sorts_names_naturally(service: Service, page: Watched) -> None:
    from app.db.base import utcnow
    from app.db.engine import Database
    from app.db.models import Experiment

    tag = "natural-names"
    names = ["run 10", "run 2", "Run 1", "run 9", "run 11"]
    db = Database(f"sqlite:///{service.data_dir / 'softmpc.db'}")
    try:
        with db.write() as s:
            for name in names:
                s.add(Experiment(name=name, status="succeeded", plant="analytical", params={}, tags=[tag],
                                 created_at=utcnow(), finished_at=utcnow()))  # fmt: skip
    finally:
        db.dispose()
    pg = page.page
    pg.goto(f"/experiments?tag={tag}")
    wait_ready(pg)
    pg.locator("#list table").wait_for()
    head = pg.locator('#list th[data-field="attributes.name"] button')
    head.click()
    pg.wait_for_function(
        "() => document.querySelector('#list th[data-field=\"attributes.name\"]')?.getAttribute('aria-sort') === 'ascending'"
    )

    def shown() -> list[str]:
        return [t.strip() for t in pg.locator("#list tbody tr td a[href^='/experiments/']").all_inner_texts()]

    assert shown() == ["Run 1", "run 2", "run 9", "run 10", "run 11"]
    head.click()
    pg.wait_for_function(
        "() => document.querySelector('#list th[data-field=\"attributes.name\"]')?.getAttribute('aria-sort') === 'descending'"
    )
    assert shown() == ["run 11", "run 10", "run 9", "run 2", "Run 1"]
    # the "Sort by: name" choice too
    pg.goto(f"/experiments?tag={tag}&sort=name")
    wait_ready(pg)
    pg.locator("#list table").wait_for()
    pg.wait_for_function("() => document.querySelectorAll('#list tbody tr').length === 5")
    assert shown() == ["Run 1", "run 2", "run 9", "run 10", "run 11"]
    assert page.problems() == []
