"""A real browser (Debian's Chromium, headless, WebGL through SwiftShader) shows the live view in an iframe of a
dashboard page, the viser scene connects through the relay and the tip node moves while a closed loop runs.

Screenshots go to test-artifacts/live-view-*.png."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from app.live.publisher import FramePublisher

from .conftest import running_service, short_run

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
TIP_JS = """() => {
  const m = window.__viserMutable;
  const node = m && m.nodeRefFromName && m.nodeRefFromName["/joint/tip"];
  return node ? [node.position.x, node.position.y, node.position.z] : null;
}"""


@pytest.fixture(scope="module")
def chromium() -> Path:
    if not CHROMIUM.is_file():
        if os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} missing in CI (apt-get install -y chromium)")
        pytest.skip(f"{CHROMIUM} not installed")
    return CHROMIUM


@pytest.mark.browser
def test_live_view_in_the_dashboard_iframe(chromium: Path, tmp_path: Path, artifacts_dir: Path) -> None:
    from playwright.sync_api import sync_playwright

    with running_service(tmp_path) as (app, base), sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(chromium), args=FLAGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1100, "height": 700})
            page.goto(f"{base}/", wait_until="domcontentloaded")
            # The dashboard embeds the view as a same-origin iframe at /viser/ (its experiment page does so for a
            # running experiment); put one on the dashboard page the same way.
            page.evaluate(
                """() => { const f = document.createElement('iframe'); f.id = 'live-frame';
                f.src = '/viser/'; f.style = 'width:1060px;height:600px;border:1px solid #999';
                document.body.prepend(f); }"""
            )
            handle = page.wait_for_selector("#live-frame")
            viewer = handle.content_frame()
            assert viewer is not None
            viewer.wait_for_function(TIP_JS, timeout=60_000)  # connected: the scene's nodes exist
            start = viewer.evaluate(TIP_JS)
            assert start is not None
            page.screenshot(path=str(artifacts_dir / "live-view-connected.png"))

            seen: list[Any] = [start]
            done, stop = threading.Event(), threading.Event()

            def experiment() -> None:
                pub = FramePublisher(app.state.live.receiver_address, "browser-run", label="browser test")
                try:
                    short_run(pub, duration_s=10.0, stop=stop)  # stopped early once the browser saw it move
                finally:
                    pub.close()
                    done.set()

            worker = threading.Thread(target=experiment)
            worker.start()
            deadline = (
                time.monotonic() + 40
            )  # SwiftShader redraws slowly: the client applies updates per frame
            while not done.is_set() and time.monotonic() < deadline:
                pos = viewer.evaluate(TIP_JS)
                if pos != seen[-1]:
                    seen.append(pos)
                    if len(seen) == 3:  # the start and two changes: it moves
                        page.screenshot(path=str(artifacts_dir / "live-view-running.png"))
                        stop.set()
                page.wait_for_timeout(50)
            stop.set()
            worker.join()
            page.wait_for_timeout(1000)
            seen.append(viewer.evaluate(TIP_JS))
            page.screenshot(path=str(artifacts_dir / "live-view-finished.png"))
            distinct = {tuple(round(c, 5) for c in p) for p in seen if p}
            assert len(distinct) >= 3, seen  # the tip moved during the run
            # The joint bent away from straight (tip no longer at (0, 0, h)).
            assert abs(seen[-1][0]) + abs(seen[-1][1]) > 0.01
            assert viewer.url.startswith(f"{base}/viser")
        finally:
            browser.close()
