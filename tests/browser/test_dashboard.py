"""The operator dashboard in a real browser (Debian's chromium) against a real ``softmpc serve``."""

from __future__ import annotations

import importlib.util
import json
import re
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.browser.conftest import Service, Watched, _start, _stop, new_context, wait_ready

pytestmark = pytest.mark.browser

TERMINAL = {"succeeded", "failed", "cancelled", "lost"}


def _wait_record(svc: Service, path: str, timeout_s: float = 120) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        rec = svc.api("GET", path).json()
        if rec["status"] in TERMINAL or time.monotonic() > deadline:
            return rec
        time.sleep(0.5)


def _shot(w: Watched, shots: Path, name: str, *, full_page: bool = True) -> None:
    # Generous: a page with the WebGL live view renders in software (swiftshader) on a busy CPU.
    w.page.screenshot(path=str(shots / f"{name}.png"), full_page=full_page, timeout=90_000)


# ---------------------------------------------------------------------------------------------- pages


def test_every_page_renders_without_errors_and_is_screenshotted(
    service: Service, page: Watched, shots: Path
) -> None:
    pg = page.page
    ds = service.api(
        "POST",
        "/api/v1/datasets",
        json={
            "plant": "analytical",
            "runs": 2,
            "duration_s": 2.0,
            "seed": 3,
            "name": "two short runs",
            "tags": ["demo"],
        },
    )
    assert ds.status_code == 202, ds.text
    ds_id = ds.json()["id"]
    assert _wait_record(service, f"/api/v1/datasets/{ds_id}")["status"] == "succeeded"
    # A long diagnostic job, so that the overview and a job page show something running.
    sleeper = service.api("POST", "/api/v1/jobs", json={"kind": "sleep", "seconds": 120, "steps": 240}).json()
    try:
        pg.goto("/")
        running = pg.locator("#running li", has_text="sleep")
        running.first.wait_for()
        pg.wait_for_function(
            "[...document.querySelectorAll('[data-count]')].every(n => n.textContent !== '–')"
        )
        assert pg.locator('[data-count="datasets"]').inner_text() == "1"
        assert pg.locator('[data-count="pipelines"]').inner_text() == "0"
        _shot(page, shots, "overview")

        pg.goto("/datasets")
        row = pg.locator("#list tbody tr", has_text="two short runs")
        row.wait_for()
        assert row.locator(".badge").inner_text().lower() == "succeeded"
        _shot(page, shots, "datasets")

        pg.goto(f"/datasets/{ds_id}")
        pg.locator("#plots canvas").first.wait_for()
        assert pg.locator("#plots .plot").count() >= 3  # commands, pressures, angles, velocities
        assert pg.locator("#rec-status").inner_text().lower() == "succeeded"
        _shot(page, shots, "dataset")

        pg.goto(f"/jobs/{sleeper['id']}")
        pg.locator("#stream-state", has_text="Live").wait_for()
        assert pg.locator("#rec-status").inner_text().lower() == "running"
        assert pg.locator("#cancel").is_visible()
        _shot(page, shots, "job-running")

        for path, name, ready in [
            ("/models", "models", "#list p, #list table"),
            ("/experiments", "experiments", "#list p, #list table"),
            ("/pipelines", "pipelines", "#list p, #list table"),
            ("/jobs", "jobs", "#list table"),
            ("/compare", "compare", "#pick-list p, #pick-list label"),
            ("/new/dataset", "form-dataset", "#new-form"),
            ("/new/model", "form-model", "#new-form"),
            ("/new/experiment", "form-experiment", "#new-form"),
            ("/new/reproduce", "form-reproduce", "#new-form"),
        ]:
            pg.goto(path)
            pg.locator(ready).first.wait_for()
            pg.wait_for_load_state("networkidle")
            assert pg.locator("h1").inner_text().strip(), path
            _shot(page, shots, name)

        # A running experiment shows the live 3D view (the /viser/ relay) in an iframe.
        exp = service.api(
            "POST",
            "/api/v1/experiments",
            json={
                "plant": "analytical",
                "name": "live view",
                "nempc": {"population": 16, "control_dt": 0.02},
                "reference": {"kind": "random_steps", "n": 2, "hold_s": 10.0},
            },
        )
        assert exp.status_code == 202, exp.text
        eid = exp.json()["id"]
        try:
            pg.goto(f"/experiments/{eid}")
            pg.locator('#rec-status[data-status="running"]').wait_for(timeout=60_000)
            frame = pg.locator("#live-frame")
            frame.wait_for()
            assert frame.get_attribute("src") == "/viser/"
            pg.frame_locator("#live-frame").locator("body").wait_for()
            _shot(page, shots, "experiment-running", full_page=False)
        finally:
            service.api("POST", f"/api/v1/jobs/{exp.json()['job_id']}/cancel")

        # Cancel from the browser: the badge follows the job to "cancelled" without a reload.
        pg.goto(f"/jobs/{sleeper['id']}")
        pg.locator("#cancel").click()
        pg.locator('#rec-status[data-status="cancelled"]').wait_for(timeout=40_000)
        assert service.api("GET", f"/api/v1/jobs/{sleeper['id']}").json()["status"] == "cancelled"
        _shot(page, shots, "job-cancelled")
    finally:
        service.api("POST", f"/api/v1/jobs/{sleeper['id']}/cancel")
    assert page.problems() == []


def test_a_crashed_job_shows_as_failed_with_its_error_and_log(service: Service, page: Watched) -> None:
    job = service.api(
        "POST", "/api/v1/jobs", json={"kind": "sleep", "seconds": 2, "steps": 4, "fail_at_step": 1}
    )
    assert job.status_code == 202, job.text
    pg = page.page
    pg.goto(f"/jobs/{job.json()['id']}")
    pg.locator('#rec-status[data-status="failed"]').wait_for(timeout=60_000)
    assert "diagnostic failure at step 1" in pg.locator("#rec-error").inner_text()
    assert pg.locator("#cancel").is_hidden()
    assert pg.locator("#log-box").evaluate("d => d.open") is True
    pg.locator("#log", has_text="sleep step 1/4").wait_for()
    assert service.api("GET", f"/api/v1/jobs/{job.json()['id']}").json()["status"] == "failed"
    assert page.problems() == []


def test_sorting_by_a_metric_orders_every_page_not_just_the_first(service: Service, page: Watched) -> None:
    """30 experiments (more than a page of 25), the lowest ITAE created first: sorting by ITAE puts it on page 1."""
    from app.db.recording import record

    # created in ascending ITAE: newest-first shows the worst first
    itaes = [0.01 * (i + 1) for i in range(30)]
    for i, itae in enumerate(itaes):
        with record("experiment", params={"plant": "rig"}, seed=i, data_dir=service.data_dir,
                    name=f"sorted-{i:02d}", tags=["sorting"]) as rec:  # fmt: skip
            rec.set_metrics({"itae": itae, "mean_error": 0.1})
    pg = page.page
    pg.goto("/experiments?tag=sorting")
    wait_ready(pg)
    pg.locator("#list table").wait_for()
    names = pg.locator("#list tbody tr td:nth-child(2)")
    assert names.first.inner_text().strip() == "sorted-29"  # newest first by default
    pg.select_option("#filter-sort", value="metrics.itae")
    pg.locator('#filters button[type="submit"]').click()
    pg.locator("#list tbody tr", has_text="sorted-00").first.wait_for(timeout=30_000)
    shown = [t.strip() for t in names.all_inner_texts()]
    assert shown[:3] == ["sorted-00", "sorted-01", "sorted-02"] and len(shown) == 25
    assert "sort=metrics.itae" in pg.url
    assert page.problems() == []


def test_the_forms_take_the_typed_configs_defaults_and_bounds(service: Service, page: Watched) -> None:
    """Defaults and bounds in the form are the API schema's (OpenAPI), not restated by the dashboard."""
    openapi = service.api("GET", "/openapi.json").json()
    nempc = openapi["components"]["schemas"]["NEMPCConfig"]["properties"]
    pg = page.page
    pg.goto("/new/experiment")
    wait_ready(pg)
    # The planner's fields: the body's "nempc" group, or the "planner" union's NEMPC variant.
    population = pg.locator(
        '[data-path="nempc.population"]:not([disabled]), [data-path="planner.population"]:not([disabled])'
    )
    assert population.input_value() == str(nempc["population"]["default"])
    assert population.get_attribute("min") == str(int(nempc["population"]["minimum"]))
    assert population.get_attribute("max") == str(int(nempc["population"]["maximum"]))
    # An exclusive bound (HTML cannot express it) is checked by the page's own script.
    elite = pg.locator(
        '[data-path="nempc.elite_fraction"]:not([disabled]), '
        '[data-path="planner.elite_fraction"]:not([disabled])'
    )
    elite.fill("1")
    assert elite.evaluate("e => e.checkValidity()") is False
    elite.fill("0.5")
    assert elite.evaluate("e => e.checkValidity()") is True
    assert page.problems() == []


def test_an_invalid_value_shows_that_fields_error_and_creates_nothing(
    service: Service, page: Watched
) -> None:
    pg = page.page
    before = service.api("GET", "/api/v1/datasets").json()["total"]
    posts: list[str] = []
    pg.on("request", lambda r: posts.append(r.url) if r.method == "POST" else None)
    pg.goto("/new/dataset")
    wait_ready(pg)
    # Keyboard: the first Tab reaches the skip link.
    pg.keyboard.press("Tab")
    assert pg.evaluate("document.activeElement.textContent.trim()") == "Skip to content"
    pg.select_option('[data-path="plant"], [data-variant="plant"]', label="analytical")
    pg.fill('[data-path="duration_s"]', "2")

    # 1. In the browser: runs = 0 is below the schema's minimum; nothing is sent.
    pg.fill('[data-path="runs"]', "0")
    pg.click("#submit")
    err = pg.locator('[data-error-for="runs"]')
    err.wait_for()
    assert err.inner_text().strip()
    assert pg.locator('[data-path="runs"]').get_attribute("aria-invalid") == "true"
    assert pg.evaluate("document.activeElement.dataset.path") == "runs"  # focus moves to the bad field
    assert posts == []

    # 2. On the server: a tag the schema's pattern refuses (the browser does not check list items).
    pg.fill('[data-path="runs"]', "2")
    pg.fill('[data-path="tags"]', "ok, not ok!")
    with pg.expect_response(
        lambda r: r.url.endswith("/api/v1/datasets") and r.request.method == "POST"
    ) as resp:
        pg.click("#submit")
    assert resp.value.status == 422
    tag_err = pg.locator('[data-error-for="tags"]')
    tag_err.wait_for()
    assert "pattern" in tag_err.inner_text().lower()
    assert pg.locator('[data-error-for="runs"]').is_hidden()

    # 3. A model-level rule ("runs: required unless preset is given") lands at its field too.
    pg.fill('[data-path="tags"]', "")
    pg.fill('[data-path="runs"]', "")
    with pg.expect_response(
        lambda r: r.url.endswith("/api/v1/datasets") and r.request.method == "POST"
    ) as resp:
        pg.click("#submit")
    assert resp.value.status == 422
    runs_err = pg.locator('[data-error-for="runs"]')
    runs_err.wait_for()
    assert "preset" in runs_err.inner_text()
    assert pg.url.endswith("/new/dataset")
    assert service.api("GET", "/api/v1/datasets").json()["total"] == before
    assert page.problems(allow=frozenset({422})) == []


def test_login_once_when_a_token_is_configured(browser: Any, service: Service, shots: Path) -> None:
    ctx = new_context(browser, service, logged_in=False)
    pg = ctx.new_page()
    try:
        assert httpx.get(f"{service.url}/api/v1/datasets").status_code == 401
        pg.goto("/datasets?status=succeeded")
        assert "/login" in pg.url
        pg.fill("#token", "wrong")
        pg.click("#login-submit")
        pg.locator("#token-error").wait_for()
        _shot(Watched(pg, service.url), shots, "login-refused")
        pg.fill("#token", service.token)
        pg.click("#login-submit")
        pg.wait_for_url(re.compile(r"/datasets\?status=succeeded$"))
        # The page's API calls carry the session cookie: the list loads instead of a 401.
        pg.locator("#list table, #list p").first.wait_for()
        assert "Cannot list" not in pg.locator("#list").inner_text()
        cookie = next(c for c in ctx.cookies() if c["name"] == "softmpc_token")
        assert cookie["httpOnly"] and cookie["sameSite"] == "Strict"
        pg.goto("/")
        assert "/login" not in pg.url
        # Logging out ends the session: the next page asks again.
        pg.click("text=Log out")
        pg.wait_for_url(re.compile(r"/login"))
        pg.goto("/experiments")
        assert "/login" in pg.url
    finally:
        ctx.close()


# ----------------------------------------------------------------------------------------- reproduce


@pytest.fixture
def empty_service(tmp_path: Path) -> Any:
    svc = _start(tmp_path, {"SOFTMPC_LIVE": "false"})
    yield svc
    _stop(svc.process)


@pytest.mark.slow
@pytest.mark.skipif(
    importlib.util.find_spec("core.experiments.reproduce") is None,
    reason="core.experiments.reproduce missing",
)
def test_reproduce_the_paper_from_an_empty_database(
    browser: Any, empty_service: Service, shots: Path
) -> None:
    svc = empty_service
    assert svc.api("GET", "/api/v1/pipelines").json()["total"] == 0
    ctx = new_context(browser, svc)
    pg = ctx.new_page()
    pg.set_default_timeout(20_000)
    w = Watched(pg, svc.url)
    pg.on("pageerror", lambda exc: w.errors.append(f"page error: {exc}"))
    try:
        pg.goto("/new/reproduce")
        wait_ready(pg)
        pg.select_option('[data-path="preset"]', label="smoke")
        pg.fill('[data-path="name"]', "smoke reproduce")
        pg.click("#submit")
        pg.wait_for_url(re.compile(r"/pipelines/\d+$"))
        pid = int(pg.url.rsplit("/", 1)[1])
        # The progress bar advances while the pipeline runs (streamed, no reload).
        seen: list[int] = []
        shot_running = False
        deadline = time.monotonic() + 420
        while time.monotonic() < deadline:
            seen.append(int(pg.locator("#progress").get_attribute("aria-valuenow") or 0))
            status = pg.locator("#rec-status").get_attribute("data-status")
            if status in TERMINAL:
                break
            if 10 <= seen[-1] < 100 and not shot_running:
                _shot(w, shots, "pipeline-running")
                shot_running = True
            pg.wait_for_timeout(1000)
        assert status == "succeeded", svc.api("GET", f"/api/v1/pipelines/{pid}").text
        assert len(set(seen)) >= 3 and seen == sorted(seen), seen
        assert seen[-1] == 100
        link = pg.locator("#open-compare")
        link.wait_for()
        pg.locator("#results table").wait_for()
        _shot(w, shots, "pipeline-finished")

        link.click()
        pg.wait_for_url(re.compile(r"/compare\?"))
        pg.locator("#cmp-plots canvas").first.wait_for()
        pg.wait_for_timeout(500)
        drawn = pg.locator("#cmp-plots canvas").first.evaluate(
            """c => { const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
                      let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n; }"""
        )
        assert drawn > 1000
        # Table 2 in the page carries exactly the API's numbers.
        cells = pg.locator("#table2-table td[data-metric]")
        page_values = {
            (
                c.evaluate("e => e.closest('tr').dataset.experiment"),
                c.get_attribute("data-metric"),
            ): c.get_attribute("data-value")
            for c in cells.all()
        }
        api_rows = _api_table2(svc, pid, pg.url)
        assert api_rows, "the API reports no rows"
        for (exp, metric), value in api_rows.items():
            shown = page_values[(exp, metric)]
            if value is None:
                assert shown == ""
            else:
                assert float(shown) == pytest.approx(value, rel=1e-12), (exp, metric)
        _shot(w, shots, "compare")
        assert w.problems() == []
    finally:
        ctx.close()


def _api_table2(svc: Service, pid: int, url: str) -> dict[tuple[str, str], float | None]:
    """Table 2 as the API gives it: /compare for the pipeline's experiment records, else its results.json."""
    cols = ("itae", "mean_error", "median_error", "execution_time_s")
    m = re.search(r"experiments=([\d,]+)", url)
    if m:
        rows = svc.api("GET", f"/api/v1/compare?experiments={m.group(1)}").json()["rows"]
        return {(str(r["experiment_id"]), c): r[c] for r in rows for c in cols}
    listing = svc.api("GET", f"/api/v1/pipelines/{pid}/artifacts").json()
    res = next(a for a in listing if a["name"] == "results.json")
    results = json.loads(svc.api("GET", res["url"]).text)
    out: dict[tuple[str, str], float | None] = {}
    for name, metrics in results["experiments"].items():
        for c in cols:
            v = metrics.get("step_time_ms_median") if c == "execution_time_s" else metrics.get(c)
            out[(name, c)] = None if v is None else (v / 1000 if c == "execution_time_s" else v)
    return out


def test_the_header_estop_goes_through_the_rest_api(service: Service, page: Watched) -> None:
    """The e-stop button on every page posts to /api/v1/estop and says what it reached."""
    pg = page.page
    pg.goto("/experiments")
    with pg.expect_request(lambda r: r.url.endswith("/api/v1/estop") and r.method == "POST") as req:
        pg.get_by_role("button", name="E-stop").click()
    assert json.loads(req.value.post_data or "{}")["reason"] == "e-stop from the dashboard"
    pg.locator("#estop-status", has_text="E-stop").wait_for()
    # nothing is connected or running in this service, and the page says so rather than claiming a stop
    assert "nothing was running" in pg.locator("#estop-status").inner_text()
    assert page.problems() == []
