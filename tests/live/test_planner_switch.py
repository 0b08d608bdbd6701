"""Issue 15 item 4: the live view's Planner folder changes a running simulated experiment.

In a real browser (Debian's Chromium) on a real service (``softmpc serve`` with a token, real worker processes):
the folder reads what the followed run plans with (``GET .../control``), an operator raises the angle weight and
then switches NEMPC to MPPI in the viser GUI, each change posts to ``POST /api/v1/experiments/{id}/control``
with the service's token, the panel shows the answer and, from the frames, which planner and settings version
produced what it draws; MPPI's sampled paths are drawn and named in the legend. After the run is cancelled, its
time series (timeseries.csv) changes ``settings_version`` / ``planner`` exactly at the rows that result.json's
``meta.events[i].step`` names.

Without a browser: the folder's refusal (a fixed field) is shown at the control it names, on a real service.
Screenshots go to test-artifacts/live-planner-*.png.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.browser.conftest import CHROMIUM, FLAGS, Service, _start, _stop, new_context
from tests.service.conftest import wait_for as service_wait_for

#: The analytical plant and model, a small NEMPC population, two 60 s steps: it lasts (paced to 1× through the
#: REST control) until the test cancels it.
LONG: dict[str, Any] = {
    "name": "live planner switch",
    "plant": {"plant": "analytical"},
    "model": {"kind": "analytical"},
    "planner": {"planner": "nempc", "population": 16, "control_dt": 0.02, "seed": 3},
    "reference": {"kind": "steps", "targets": [[0.3, -0.2], [-0.2, 0.3]], "hold_s": 60.0},
    "seed": 5,
}
#: Bounds on waiting for work (a loaded machine: a browser action can take tens of seconds).
WAIT_S = 240.0


def wait_for(predicate: Callable[[], Any], what: str, timeout: float = WAIT_S) -> Any:
    return service_wait_for(predicate, timeout, what)


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    s = _start(tmp_path_factory.mktemp("planner-switch"), {"SOFTMPC_WORKERS": "1"})
    yield s
    _stop(s.process)


def _start_long(svc: Service) -> tuple[int, int]:
    r = svc.api("POST", "/api/v1/experiments", json=LONG)
    assert r.status_code == 202, r.text
    exp, job = r.json()["id"], r.json()["job_id"]
    wait_for(
        lambda: (
            (s := svc.api("GET", f"/api/v1/experiments/{exp}/control")).status_code == 200
            and s.json().get("planner")
        ),
        "the run's control channel",
    )
    return exp, job


def _finish(svc: Service, job: int) -> None:
    svc.api("POST", f"/api/v1/jobs/{job}/cancel")
    wait_for(
        lambda: (
            svc.api("GET", f"/api/v1/jobs/{job}").json()["status"] in ("cancelled", "succeeded", "failed")
        ),
        "the run to end",
    )


def _js_click(locator: Any) -> None:
    """Click through the DOM (a loaded SwiftShader page is rarely 'stable' for Playwright's pointer click)."""
    locator.evaluate("el => el.click()")


def _set_number(page: Any, label: str, value: str) -> None:
    """Type ``value`` into the number box of viser control ``label`` (a slider's box beside its track)."""
    row = page.locator("div.mantine-Flex-root", has=page.get_by_text(label, exact=True)).last
    box = row.locator("input.mantine-NumberInput-input").first
    box.wait_for(state="visible", timeout=WAIT_S * 1000)
    box.fill(value, timeout=WAIT_S * 1000)
    box.press("Enter", timeout=WAIT_S * 1000)


@pytest.mark.browser
def test_weight_and_planner_changed_in_the_browser_reach_the_steps_and_the_record(
    svc: Service, tmp_path: Path, artifacts_dir: Path
) -> None:
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} missing: run `make browser`")
    from playwright.sync_api import sync_playwright

    exp, job = _start_long(svc)
    try:
        paced = svc.api("POST", f"/api/v1/experiments/{exp}/control", json={"realtime_factor": 1.0})
        assert paced.status_code == 200 and paced.json()["realtime_factor"] == 1.0, paced.text
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS, headless=True)
            try:
                context = new_context(browser, svc)
                page = context.new_page()
                page.set_default_timeout(WAIT_S * 1000)
                page.set_viewport_size({"width": 900, "height": 700})
                page.goto("/viser/")
                folder = page.get_by_text("Planner", exact=True).locator("visible=true").first
                folder.wait_for()
                _js_click(folder)  # open the folder
                # the folder read the run's state: enabled, with its population
                samples = page.get_by_label("Samples per step")
                samples.wait_for(state="visible")
                wait_for(
                    lambda: samples.is_enabled() and samples.input_value() == "16", "the state in the GUI"
                )
                page.get_by_text(f"Experiment {exp} runs NEMPC").wait_for()
                page.get_by_text("planner NEMPC").wait_for()  # the frame's planner in the metrics line
                page.screenshot(path=str(artifacts_dir / "live-planner-nempc.png"))

                # 1. the angle weight, in place
                _set_number(page, "Angle weight q[6:8]", "120")
                page.get_by_text("accepted: settings v1").wait_for()
                state = wait_for(
                    lambda: (
                        (s := svc.api("GET", f"/api/v1/experiments/{exp}/control").json())["settings_version"]
                        >= 1
                        and s
                    ),
                    "the weight to reach the steps",
                )
                assert state["planner"]["q"][6:8] == [120.0, 120.0] and state["planner"]["planner"] == "nempc"
                page.get_by_text("settings v1").first.wait_for()

                # 2. the planner: NEMPC → MPPI, at the same budget
                select = page.get_by_label("Planner", exact=True)
                _js_click(select)
                option = page.get_by_role("option", name="mppi")
                option.wait_for()
                _js_click(option)
                page.get_by_text("accepted: settings v2").wait_for()
                state = wait_for(
                    lambda: (
                        (s := svc.api("GET", f"/api/v1/experiments/{exp}/control").json())["settings_version"]
                        == 2
                        and s
                    ),
                    "the switch to reach the steps",
                )
                assert state["planner"]["planner"] == "mppi" and state["planner"]["samples"] == 16
                assert state["planner"]["q"][6:8] == [120.0, 120.0]  # the shared fields carried over
                page.get_by_text("planner MPPI").wait_for()
                page.get_by_text(f"Experiment {exp} runs MPPI").wait_for()
                # MPPI's sampled paths are drawn, and named in the legend as drawn now
                visible = """(name) => { const n = window.__viserMutable.nodeRefFromName[name];
                    return n ? n.visible : null; }"""
                wait_for(lambda: page.evaluate(visible, "/plan/elites") is True, "MPPI's sampled paths")
                legend = page.get_by_text("Legend", exact=True).locator("visible=true").first
                _js_click(legend)
                page.get_by_text("elite plans of MPPI").locator("visible=true").first.wait_for()
                assert "drawn now" in page.get_by_text("elite plans of MPPI").locator(
                    "visible=true"
                ).first.evaluate("e => e.parentElement.textContent")
                page.screenshot(path=str(artifacts_dir / "live-planner-mppi.png"))
                context.close()
            finally:
                browser.close()
    finally:
        _finish(svc, job)

    rows = list(
        csv.DictReader(
            io.StringIO(svc.api("GET", f"/api/v1/experiments/{exp}/artifacts/timeseries.csv").text)
        )
    )
    events = svc.api("GET", f"/api/v1/experiments/{exp}/artifacts/result.json").json()["meta"]["events"]
    assert [(e["settings_version"], e["planner"], e["source"]) for e in events] == [
        (1, "nempc", "api"),
        (2, "mppi", "api"),
    ]
    versions = [int(r["settings_version"]) for r in rows]
    planners = [r["planner"] for r in rows]
    s1, s2 = events[0]["step"], events[1]["step"]
    assert 0 < s1 < s2 < len(rows)
    # the time series changes exactly at the steps the record names
    assert set(versions[:s1]) == {0} and set(versions[s1:s2]) == {1} and set(versions[s2:]) == {2}
    assert set(planners[:s2]) == {"nempc"} and set(planners[s2:]) == {"mppi"}
    assert events[0]["in_place"] is True and events[1]["in_place"] is False


def test_a_refused_change_is_shown_at_the_control_it_names(svc: Service) -> None:
    """The folder of a live view (headless here: the service's own, through the same REST path) posts a change
    the run refuses: the answer names the field, the control gets the message as its hint, nothing changes."""
    from app.live.planner_panel import PlannerFolder

    exp, job = _start_long(svc)
    try:

        def call(eid: str, body: dict[str, Any] | None) -> tuple[int, dict[str, Any]]:
            url = f"{svc.url}/api/v1/experiments/{eid}/control"
            headers = {"Authorization": f"Bearer {svc.token}"}
            r = (
                httpx.get(url, headers=headers, timeout=30)  # a loaded machine: httpx's 5 s is too short
                if body is None
                else httpx.post(url, json=body, headers=headers, timeout=30)
            )
            return r.status_code, r.json()

        import viser

        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        try:
            folder = PlannerFolder(server.gui, call)
            folder.follow(str(exp), True)
            wait_for(lambda: folder.state is not None, "the folder to read the state")
            assert folder.kind.value == "nempc" and folder.params["Samples per step"].value == 16
            assert not folder.kind.disabled
            folder.submit({"planner": {"population": 2}})  # below NEMPC's bound (8)
            wait_for(lambda: folder.answers, "the answer")
            assert folder.answers[0]["status"] == 422
            assert folder.answer_md.content.startswith("✗ refused: planner.population:")
            assert (folder.params["Samples per step"].hint or "").startswith("refused:")
            assert folder.params["Samples per step"].value == 16  # the run's value shown again
            folder.submit({"paused": True})
            wait_for(lambda: len(folder.answers) == 2, "the second answer")
            assert folder.answers[1]["status"] == 200 and folder.state is not None and folder.state["paused"]
            assert "paused" in folder.md.content
            state = svc.api("GET", f"/api/v1/experiments/{exp}/control").json()
            assert state["requested_settings_version"] == 0 and state["paused"] is True
        finally:
            server.stop()
    finally:
        _finish(svc, job)
