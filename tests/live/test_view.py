"""The live view's GUI logic: following running experiments, switching between them, replaying a finished one."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.live.publisher import FramePublisher
from app.live.replay import ArtifactCatalog, load_timeseries
from app.live.view import LiveView
from core.physics import kinematics as kin

from .conftest import short_run

H = 0.21


def wait(cond: Callable[[], bool], timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return False


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any]:
    """A real short closed-loop run, stored as the runner writes it."""
    root = tmp_path_factory.mktemp("artifacts")
    result = short_run(None, duration_s=0.2)
    result.write_csv(root / "experiments" / "exp-a" / "timeseries.csv")
    return root, result


@pytest.fixture
def view(finished: tuple[Path, Any]) -> Iterator[LiveView]:
    v = LiveView(port=0, catalog=ArtifactCatalog(finished[0])).start()
    yield v
    v.stop()


def tip_of(x: np.ndarray) -> np.ndarray:
    return kin.tip_position(np.asarray(x[6:8], dtype=float), H)


def frame(t: float, u: float, v: float) -> dict[str, Any]:
    return {"t": t, "x_meas": [200, 8, 8, 100, 0, 0, u, v], "ref": [u, v], "plan": [[u, v]], "metrics": {}}


def test_timeseries_round_trip(finished: tuple[Path, Any]) -> None:
    root, result = finished
    ts = load_timeseries(root / "experiments" / "exp-a" / "timeseries.csv")
    np.testing.assert_allclose(ts.t, result.t, atol=1e-6)
    np.testing.assert_allclose(ts.x_meas, result.x_meas, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(ts.ref, result.ref, atol=1e-6)
    assert ts.x_true is not None and ts.plan_end is not None
    f = ts.frame(len(ts.t) - 1)
    assert f["plan"][1] == pytest.approx(result.plan[-1, -1].tolist(), abs=1e-5)
    assert ts.index_at(ts.t[3] + 1e-4) == 3 and ts.index_at(-1.0) == 0 and ts.index_at(1e9) == len(ts.t) - 1


def test_follows_the_newest_running_experiment_and_switches(view: LiveView) -> None:
    a = FramePublisher(view.receiver_address, "a", max_rate_hz=200)
    a(frame(0.0, 0.3, 0.0))
    assert wait(lambda: np.allclose(view.scene.tip.position, tip_of(np.array(frame(0, 0.3, 0.0)["x_meas"]))))
    b = FramePublisher(view.receiver_address, "b", max_rate_hz=200)
    b(frame(0.0, -0.5, 0.2))
    # auto: the newest running experiment (b)
    assert wait(lambda: np.allclose(view.scene.tip.position, kin.tip_position(np.array([-0.5, 0.2]), H)))
    assert wait(lambda: {"live: a (running)", "live: b (running)"} <= set(view.choices()))
    view.select(("live", "a"))
    a(frame(0.01, 0.35, 0.0))
    b(frame(0.01, -0.6, 0.2))
    assert wait(lambda: np.allclose(view.scene.tip.position, kin.tip_position(np.array([0.35, 0.0]), H)))
    assert "**a**" in view.status_md.content and not view.stop_button.disabled
    a.close()
    assert wait(lambda: view.stop_button.disabled)  # a finished: nothing to stop
    assert wait(lambda: "live: a (finished)" in view.choices())
    view.select(("auto", ""))
    b(frame(0.02, -0.7, 0.2))
    assert wait(lambda: np.allclose(view.scene.tip.position, kin.tip_position(np.array([-0.7, 0.2]), H)))
    b.close()


def test_replay_with_slider_play_and_speed(view: LiveView, finished: tuple[Path, Any]) -> None:
    _, result = finished
    assert wait(lambda: "replay: experiments/exp-a" in view.choices())
    view.select(("replay", "experiments/exp-a"))
    assert not view.slider.disabled and not view.play_button.disabled
    assert view.slider.max == pytest.approx(result.t[-1] - result.t[0], abs=1e-6)
    assert wait(lambda: np.allclose(view.scene.tip.position, tip_of(result.x_meas[0]), atol=1e-6))
    view.seek(float(result.t[5] - result.t[0]))
    assert wait(lambda: np.allclose(view.scene.tip.position, tip_of(result.x_meas[5]), atol=1e-6))
    assert "paused" in view.status_md.content
    view.play(True, speed=0.1)  # slow enough (≈1.4 s) to see it playing on a busy machine
    assert wait(lambda: "playing at 0.1×" in view.status_md.content)
    view.play(speed=10.0)  # keeps playing, faster
    assert wait(
        lambda: "playing at 10×" in view.status_md.content or "paused at 10×" in view.status_md.content
    )
    # Played to the end, it stops there with the last pose shown and the slider at the end.
    assert wait(lambda: np.allclose(view.scene.tip.position, tip_of(result.x_meas[-1]), atol=1e-6), 20)
    assert wait(lambda: "paused" in view.status_md.content)
    assert view.slider.value == pytest.approx(result.t[-1] - result.t[0], abs=0.011)
    # The plots end with the whole (short) run: θ against its reference.
    assert wait(lambda: len(view.plot_u.data[0]) == len(result.t))
    np.testing.assert_allclose(view.plot_u.data[1], result.x_meas[:, 6], atol=1e-5)
    np.testing.assert_allclose(view.plot_u.data[2], result.ref[:, 0], atol=1e-5)
    assert view.stop_button.disabled  # a replay has nothing to stop


# ------------------------------------------------------------------------------ per-browser selection

CHROMIUM = Path("/usr/bin/chromium")
TIP_JS = """() => {
  const m = window.__viserMutable;
  const node = m && m.nodeRefFromName && m.nodeRefFromName["/joint/tip"];
  return node ? [node.position.x, node.position.y, node.position.z] : null;
}"""


@pytest.mark.browser
def test_each_browser_follows_its_own_experiment(service: tuple[Any, str]) -> None:
    """Issue 18 item 5: the selection was shared by every browser (one pick and every viewer, every experiment
    page's iframe, stopped following). Now a browser that loads the view follows the newest run, and the one an
    experiment page opens (POST /live/follow, then the iframe) follows that page's run, both at once."""
    import os

    import httpx

    if not CHROMIUM.is_file():
        if os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} missing in CI (apt-get install -y chromium)")
        pytest.skip(f"{CHROMIUM} not installed")
    from playwright.sync_api import sync_playwright

    from tests.browser.conftest import FLAGS

    app, base = service
    view = app.state.live
    a = FramePublisher(view.receiver_address, "701", max_rate_hz=100, label="run a")
    b = FramePublisher(view.receiver_address, "702", max_rate_hz=100, label="run b")
    stop = threading.Event()

    def planned(t: float, u: float, v: float) -> dict[str, Any]:
        # a 5-step plan moving at 0.5 rad/s: millimetres at the tip, drawn with its direction ahead
        return {**frame(t, u, v), "plan": [[u + 0.01 * k, v] for k in range(1, 6)]}

    def stream() -> None:
        t = 0.0
        while not stop.is_set():
            a(planned(t, 0.6, 0.0))
            if t > 0.1:  # b starts later: it is the newest
                b(planned(t, -0.5, 0.3))
            t += 0.02
            time.sleep(0.04)

    worker = threading.Thread(target=stream, daemon=True)
    worker.start()
    tip_a = kin.tip_position(np.array([0.6, 0.0]), H)
    tip_b = kin.tip_position(np.array([-0.5, 0.3]), H)

    def shows(page: Any, tip: np.ndarray) -> bool:
        pos = page.evaluate(TIP_JS)
        return pos is not None and bool(np.allclose(pos, tip, atol=1e-4))

    try:
        assert wait(lambda: view.receiver.get("702") is not None, 20)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS, headless=True)
            try:
                first = browser.new_page(viewport={"width": 900, "height": 600})
                first.goto(f"{base}/viser/")
                first.wait_for_function(TIP_JS, timeout=60_000)
                assert wait(lambda: shows(first, tip_b), 90)  # auto: the newest running run
                # An experiment page for run a: it asks for its run, then loads its iframe.
                assert httpx.post(f"{base}/live/follow", params={"experiment": "701"}).status_code == 204
                second = browser.new_page(viewport={"width": 900, "height": 600})
                second.goto(f"{base}/viser/")
                second.wait_for_function(TIP_JS, timeout=60_000)
                assert wait(lambda: shows(second, tip_a), 90)
                time.sleep(0.5)
                assert shows(first, tip_b), "the first browser was switched by the second one's choice"
                assert sorted(p.selected for p in view.panels().values()) == [("auto", ""), ("live", "701")]
                # Item 6: the plan's markers and its direction ahead are in the browser's scene, visible.
                visible = """(name) => { const n = window.__viserMutable.nodeRefFromName[name];
                    return n ? n.visible : null; }"""
                for name in ("/plan/best", "/plan/points", "/plan/ahead"):
                    assert wait(lambda n=name: second.evaluate(visible, n) is True, 20), name
            finally:
                browser.close()
    finally:
        stop.set()
        worker.join(timeout=5)
        a.close()
        b.close()
