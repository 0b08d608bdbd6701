"""What hurt an operator on day one (issue 18), each in a real browser against a real ``softmpc serve``.

One page load per test where possible. Records that need no computation (a finished experiment with given
metrics, a model with a given dt) are written with ``app.db.recording.record``, as the CLI writes them; the
e-stop and the cancelled run use a real closed-loop experiment job.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest

from tests.browser.conftest import Service, Watched, wait_ready

pytestmark = pytest.mark.browser

TERMINAL = {"succeeded", "failed", "cancelled", "lost"}


def planner(name: str) -> str:
    """The selector of the planner's field ``name`` (the body's ``nempc`` group, or ``planner`` once the
    experiment body embeds the planner spec)."""
    return f'[data-path="nempc.{name}"]:not([disabled]), [data-path="planner.{name}"]:not([disabled])'


def _experiment_body(svc: Service, **kw: Any) -> dict[str, Any]:
    """A simulated experiment on the analytical plant with the analytical model, in the body shape the
    service's OpenAPI schema has (``plant``/``nempc`` strings and groups, or embedded typed specs)."""
    openapi = svc.api("GET", "/openapi.json").json()
    props = openapi["components"]["schemas"]["ExperimentCreate"]["properties"]
    settings = {"population": 16, "control_dt": 0.02}
    body: dict[str, Any] = {"reference": {"kind": "random_steps", "n": 6, "hold_s": 10.0}, **kw}
    if "planner" in props:
        body |= {"plant": {"plant": "analytical"}, "planner": {"planner": "nempc", **settings}}
    else:
        body |= {"plant": "analytical", "nempc": settings}
    return body


def _record(svc: Service, kind: str, params: dict[str, Any], metrics: dict[str, Any], **kw: Any) -> int:
    from app.db.recording import record

    with record(kind, params=params, seed=0, data_dir=svc.data_dir, **kw) as rec:
        rec.set_metrics(metrics)
    return int(rec.id)


def _job(svc: Service, job_id: int) -> dict[str, Any]:
    return dict(svc.api("GET", f"/api/v1/jobs/{job_id}").json())


def _wait(cond: Any, what: str, timeout_s: float = 120.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = cond()
        if got:
            return got
        time.sleep(0.3)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def long_run(service: Service) -> Iterator[dict[str, Any]]:
    """A simulated closed-loop experiment (analytical plant and model, small population) of 60 s of simulated
    time, running and past its first progress report. Whoever stops it first stops it."""
    r = service.api(
        "POST",
        "/api/v1/experiments",
        json=_experiment_body(service, name="long simulated run"),
    )
    assert r.status_code == 202, r.text
    exp = r.json()
    _wait(
        lambda: (j := _job(service, exp["job_id"]))["status"] == "running" and j["progress"] > 0.003,
        "the experiment to run",
    )
    yield exp
    if _job(service, exp["job_id"])["status"] not in TERMINAL:
        service.api("POST", f"/api/v1/jobs/{exp['job_id']}/cancel")


# ------------------------------------------------------------------------------------ 1. number fields


def test_an_empty_or_non_numeric_number_field_is_refused_at_the_field(
    service: Service, page: Watched
) -> None:
    """Item 1: an emptied population would silently become the paper's 1500; a typed "abc" (which the
    browser drops) likewise. Both are refused at their fields and nothing is sent."""
    pg = page.page
    posts: list[str] = []
    pg.on("request", lambda r: posts.append(r.url) if r.method == "POST" else None)
    pg.goto("/new/experiment")
    wait_ready(pg)
    population = pg.locator(planner("population"))
    population.fill("")
    horizon = pg.locator(planner("horizon"))
    horizon.fill("")
    horizon.press_sequentially("abc")  # a number input drops the letters: the value is empty
    pg.click("#submit")
    for field in (population, horizon):
        path = field.get_attribute("data-path")
        err = pg.locator(f'[data-error-for="{path}"]:visible')
        err.wait_for()
        assert "empty" in err.inner_text() or "number" in err.inner_text().lower(), path
        assert field.get_attribute("aria-invalid") == "true"
    pop_err = pg.locator(f'[data-error-for="{population.get_attribute("data-path")}"]:visible')
    assert "1500" in pop_err.inner_text()  # says what the server would have made of it
    # An optional number (duration: null = the reference's length) may stay empty.
    assert pg.locator('[data-error-for="duration_s"]').is_hidden()
    assert posts == []
    assert page.problems() == []


# ------------------------------------------------------------------- 2. presets and deadline misses


def test_the_preset_selector_fills_the_planner_and_reference(service: Service, page: Watched) -> None:
    """Item 2: the experiment form offers the reproduce presets instead of paper scale only."""
    from core.experiments.reproduce import EXPERIMENT_PRESETS

    smoke = EXPERIMENT_PRESETS["smoke"]
    pg = page.page
    pg.goto("/new/experiment")
    wait_ready(pg)
    assert pg.locator(planner("population")).input_value() == "1500"  # the typed default
    pg.select_option("#preset", value="smoke")
    assert pg.locator(planner("population")).input_value() == str(smoke.population)
    assert pg.locator(planner("horizon")).input_value() == str(smoke.horizon)
    assert float(pg.locator(planner("control_dt")).input_value()) == smoke.control_dt
    assert pg.locator('[data-variant="reference"]').input_value() == "random_steps"
    ref_n = pg.locator('[data-path="reference.n"]:not([disabled])')
    assert ref_n.input_value() == str(smoke.n_steps)
    hold = pg.locator('[data-path="reference.hold_s"]:not([disabled])')
    assert float(hold.input_value()) == smoke.hold_s
    assert "48" in pg.locator("#preset-hint").inner_text()
    # The run-time estimate: a quick bench of that planner (analytical model) on the service.
    pg.click("#estimate")
    out = pg.locator("#estimate-out", has_text="A step takes about")
    out.wait_for(timeout=60_000)
    steps = round(smoke.n_steps * smoke.hold_s / smoke.control_dt)
    assert f"{steps} steps: about" in out.inner_text() and "analytical" in out.inner_text()
    assert float(out.get_attribute("data-step-ms") or "0") > 0
    assert page.problems() == []


def test_deadline_misses_are_flagged_in_plain_words(service: Service, page: Watched) -> None:
    """Item 2: a run whose controller missed most deadlines says so on its page, in words."""
    eid = _record(
        service,
        "experiment",
        {"plant": "rig", "nempc": {"population": 1500, "control_dt": 0.02}, "duration_s": 12.0},
        {"mean_error": 0.2, "step_time_ms_median": 318.0, "deadline_misses": 578.0},
        name="too slow to keep up",
    )
    pg = page.page
    pg.goto(f"/experiments/{eid}")
    wait_ready(pg)
    flag = pg.locator("#rt-flag")
    flag.wait_for()
    text = flag.inner_text()
    assert "578 of 600 control steps (96 %) missed their deadline" in text
    assert "318 ms (median) against a 20 ms control period" in text
    assert page.problems(allow=frozenset({404})) == []  # no time series recorded


# ------------------------------------------------------------------------------------------ 4. e-stop


def test_the_estop_cancels_running_simulated_experiments_and_keeps_the_header(
    service: Service, page: Watched, long_run: dict[str, Any]
) -> None:
    """Item 4: the header's E-stop stops a simulated run (it vented hardware only), names what it stopped, and
    neither wraps the navigation nor splits its own label."""
    pg = page.page
    pg.goto("/")
    wait_ready(pg)
    header = pg.locator("header.topbar").bounding_box()
    button = pg.locator("#estop").bounding_box()
    assert header is not None and button is not None
    pg.get_by_role("button", name="E-stop").click()
    banner = pg.locator("#estop-status", has_text="cancelled")
    banner.wait_for()
    assert (
        f"experiment {long_run['id']}" in banner.inner_text() or "long simulated run" in banner.inner_text()
    )
    assert "1 simulated experiment" in banner.inner_text()
    _wait(lambda: _job(service, long_run["job_id"])["status"] == "cancelled", "the run to be cancelled", 60)
    after_h = pg.locator("header.topbar").bounding_box()
    after_b = pg.locator("#estop").bounding_box()
    assert after_h is not None and after_b is not None
    assert after_h["height"] == header["height"] and after_b["height"] == button["height"]
    assert button["height"] < 40  # one line of text
    nav = pg.locator("header.topbar nav li").all()
    tops = {round(li.bounding_box()["y"]) for li in nav}  # type: ignore[index]
    assert len(tops) == 1, "the navigation wraps"
    assert page.problems() == []


# --------------------------------------------------------------------------------------- 7. model dt


def test_the_model_dt_is_filled_from_the_model_and_a_mismatch_refused(
    service: Service, page: Watched
) -> None:
    """Item 7: dt comes from the chosen model; another value is refused at the field before anything is sent."""
    mid = _record(service, "model", {"dt": 0.05, "hidden": 16}, {"val_loss": 0.1}, name="a 50 ms model")
    pg = page.page
    posts: list[str] = []
    pg.on("request", lambda r: posts.append(r.url) if r.method == "POST" else None)
    pg.goto(f"/new/experiment?model={mid}")
    wait_ready(pg)
    dt = pg.locator(planner("dt"))
    pg.wait_for_function(
        "() => [...document.querySelectorAll('[data-path$=\".dt\"]')].some(i => i.value === '0.05')"
    )
    assert dt.input_value() == "0.05"
    dt.fill("0.02")
    pg.click("#submit")
    err = pg.locator(f'[data-error-for="{dt.get_attribute("data-path")}"]:visible')
    err.wait_for()
    assert f"model {mid}" in err.inner_text() and "0.05" in err.inner_text()
    assert posts == []
    assert page.problems() == []


def test_a_failed_run_shows_its_error_without_a_traceback(service: Service, page: Watched) -> None:
    """Item 7: an operator sees the error's message; the traceback stays in the log."""
    from app.db.recording import record

    tb = (
        "Traceback (most recent call last):\n"
        '  File "/srv/app/jobs/experiment.py", line 71, in run_experiment_job\n'
        "    result = run_closed_loop(\n"
        "ValueError: dt: the controller's 0.05 s is not the model's step of 0.02 s"
    )
    with pytest.raises(RuntimeError), record("experiment", params={"plant": "rig"}, data_dir=service.data_dir,
                                             name="failed with a traceback") as rec:  # fmt: skip
        raise RuntimeError(tb)
    pg = page.page
    pg.goto(f"/experiments/{rec.id}")
    wait_ready(pg)
    box = pg.locator("#rec-error")
    box.wait_for()
    text = box.inner_text()
    assert "the controller's 0.05 s is not the model's step of 0.02 s" in text
    assert "Traceback" not in text and 'File "' not in text
    assert page.problems(allow=frozenset({404})) == []


# -------------------------------------------------------------------------------------- 9. Table 2


def test_table2_bolds_the_best_only_among_runs_of_the_same_reference(service: Service, page: Watched) -> None:
    """Item 9: a 2 s sine run's small ITAE is not "better" than a 12 s step run's; rows are grouped by what
    they tracked and the best is marked within each group."""
    steps = {"kind": "random_steps", "n": 3, "hold_s": 4.0, "seed": 0}
    sine = {"kind": "sine", "amplitude": 0.5, "period_s": 2.0}
    a = _record(service, "experiment", {"plant": "rig", "reference": steps}, {"itae": 2.0, "mean_error": 0.3},
                name="steps A")  # fmt: skip
    b = _record(service, "experiment", {"plant": "rig", "reference": steps}, {"itae": 1.0, "mean_error": 0.2},
                name="steps B")  # fmt: skip
    c = _record(service, "experiment", {"plant": "rig", "reference": sine, "duration_s": 2.0},
                {"itae": 0.1, "mean_error": 0.1}, name="short sine")  # fmt: skip
    pg = page.page
    pg.goto(f"/compare?experiments={a},{b},{c}")
    wait_ready(pg)
    pg.locator("#table2-table").wait_for()
    best_itae = pg.locator('#table2-table td.best[data-metric="itae"]')
    assert best_itae.count() == 1
    assert pg.locator(f'#table2-table tr[data-experiment="{b}"] td.best[data-metric="itae"]').count() == 1
    assert pg.locator(f'#table2-table tr[data-experiment="{c}"] td.best').count() == 0
    groups = pg.locator("#table2-table th.group-row").all_inner_texts()
    assert len(groups) == 2 and any("sine" in g for g in groups) and any("random steps" in g for g in groups)
    assert page.problems(allow=frozenset({404})) == []  # these records have no time series


# ------------------------------------------------------------------------------------------ 11. smaller


def test_a_missing_record_says_not_found_and_jobs_are_in_the_navigation(
    service: Service, page: Watched
) -> None:
    """Item 11: /experiments/999 answered "Loading…" forever; "Jobs" was missing from the navigation."""
    pg = page.page
    resp = pg.goto("/experiments/999")
    assert resp is not None and resp.status == 404
    wait_ready(pg)
    assert pg.locator("h1").inner_text().strip() == "Experiment 999 not found"
    assert "Loading" not in pg.locator("main").inner_text()
    pg.locator("header nav a", has_text="Jobs").click()
    pg.wait_for_url("**/jobs")
    assert page.problems(allow=frozenset({404})) == []


def test_the_rest_api_docs_render_offline(service: Service, page: Watched) -> None:
    """Item 11: the footer's "REST API" (/docs) loaded Swagger UI from a CDN and was blank offline."""
    pg = page.page
    pg.goto("/docs")
    pg.locator(".swagger-ui .info .title", has_text="softmpc").wait_for(timeout=30_000)
    pg.locator(".opblock-tag", has_text="experiments").first.wait_for()
    assert page.foreign == []
    assert page.problems() == []


def test_a_cancelled_experiment_shows_how_far_it_got_and_its_metrics(
    service: Service, page: Watched, long_run: dict[str, Any]
) -> None:
    """Item 11: a cancelled run showed a full 100 % bar and "Metrics: None." though it recorded data."""
    if _job(service, long_run["job_id"])["status"] not in TERMINAL:
        service.api("POST", f"/api/v1/jobs/{long_run['job_id']}/cancel")
    _wait(lambda: _job(service, long_run["job_id"])["status"] == "cancelled", "the run to be cancelled", 60)
    pg = page.page
    pg.goto(f"/experiments/{long_run['id']}")
    wait_ready(pg)
    pg.locator('#rec-status[data-status="cancelled"]').wait_for()
    pg.locator("#partial-note").wait_for()
    text = pg.locator("#progress-text").inner_text()
    assert text != "100 %" and text.startswith("Cancelled")
    pct = int(pg.locator("#progress").get_attribute("aria-valuenow") or "100")
    assert pct < 100
    metrics = pg.locator("#metrics").inner_text()
    assert "mean_error" in metrics and "recorded before the run was cancelled" in metrics
    assert page.problems() == []
