"""The live view of one service process: a viser server, the joint scene, the GUI panel, the frame receiver
and a render thread that follows the selected experiment at up to 60 Hz (or replays a finished one).

The GUI is shared by every connected browser (one lab, one operator view): the experiment selector, status,
live metrics (tracking error, step time), pressure bars, uPlot plots of θ (u) and φ (v) against the reference
over the last seconds, a stop button that posts to the service's REST API (``POST /api/v1/jobs/{id}/cancel``,
as the dashboard does), and replay controls (time slider, play/pause, speed) for finished experiments.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser
import viser.uplot

from app.live.receiver import FrameReceiver, LiveStream
from app.live.replay import ApiCatalog, ArtifactCatalog, Catalog, ReplayEntry, Timeseries
from app.live.scene import JointGeometry, JointScene
from core.state import P_MAX

log = logging.getLogger(__name__)

AUTO = "auto: newest running"
NONE = "(no experiment)"
SPEEDS = ("0.25×", "0.5×", "1×", "2×", "4×", "10×")
PLOT_WINDOW_S = 10.0
#: The plots are redrawn at most this often (s), with at most PLOT_POINTS points each: ≈50 KB/s per client.
PLOT_PERIOD_S = 0.25
PLOT_POINTS = 250


@dataclass
class _Replay:
    entry: ReplayEntry
    ts: Timeseries
    cursor: float
    playing: bool = False
    speed: float = 1.0


def _set_text(handle: Any, text: str) -> None:
    """Assign a markdown handle's content only when it changed (each assignment is a message to every client)."""
    if handle.content != text:
        handle.content = text


def _tracking_error(frame: dict[str, Any]) -> float:
    try:
        x = np.asarray(frame.get("x_true") or frame["x_meas"], dtype=float)
        ref = np.asarray(frame["ref"], dtype=float)
        q_ref = ref[6:8] if ref.shape == (8,) else ref.reshape(-1, 2)[0]
        return float(np.linalg.norm(x[6:8] - q_ref))
    except (KeyError, TypeError, ValueError, IndexError):
        return math.nan


class LiveView:
    """Owns the viser server and everything drawn on it. ``start()`` once, ``stop()`` at shutdown.

    host/port: where viser listens (keep it on loopback: browsers reach it through the service's /viser/ relay,
    which checks the token). ``catalog`` lists finished experiments; ``cancel`` posts a job cancellation
    (``job_id -> message``), by default through the REST API at ``api_base``.
    """

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        receiver_host: str = "127.0.0.1",
        receiver_port: int = 0,
        catalog: Catalog | None = None,
        api_base: str | None = None,
        api_token: str | None = None,
        cancel: Callable[[str], str] | None = None,
        rate_hz: float = 60.0,
        geometry: JointGeometry | None = None,
    ) -> None:
        self._host, self._req_port = host, port
        self._receiver_host, self._receiver_port = receiver_host, receiver_port
        self.catalog = catalog
        self.api_base = api_base
        self.api_token = api_token
        self._cancel = cancel
        self.rate_hz = rate_hz
        self.geometry = geometry
        self.server: viser.ViserServer | None = None
        self.scene: JointScene | None = None
        self.receiver: FrameReceiver | None = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._choice_map: dict[str, tuple[str, str]] = {}
        self._selected: tuple[str, str] = ("auto", "")
        self._shown: tuple[str, int] = ("", -1)
        self._replay: _Replay | None = None
        self._finished: list[ReplayEntry] = []
        self._last_list = 0.0
        self._last_catalog = -1e9
        self._catalog_busy = threading.Event()
        self._last_plot = 0.0
        self._plotted: tuple[str, int] = ("", -1)
        self._rate_t: list[float] = []
        self.frames_drawn = 0

    # ----- life cycle -----------------------------------------------------------------------------------------
    @property
    def port(self) -> int:
        """The port viser actually bound (busy ports roll over; 0 picks any)."""
        assert self.server is not None, "LiveView not started"
        return self.server.get_port()

    @property
    def receiver_address(self) -> str:
        assert self.receiver is not None, "LiveView not started"
        return self.receiver.address

    def start(self) -> LiveView:
        self.server = viser.ViserServer(
            host=self._host, port=self._req_port, label="softmpc live", verbose=False
        )
        self.scene = JointScene(self.server, self.geometry)
        # Frame the joint (≈0.2 m tall) rather than viser's default metre-scale view.
        self.server.initial_camera.position = (0.42, -0.52, 0.36)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.11)
        self._build_gui(self.server)
        self.receiver = FrameReceiver(self._receiver_host, self._receiver_port)
        self._thread = threading.Thread(target=self._run, name="live-render", daemon=True)
        self._thread.start()
        return self

    def healthy(self) -> bool:
        """Started, and the render and receiver threads alive."""
        return (
            self.server is not None
            and self._thread is not None
            and self._thread.is_alive()
            and self.receiver is not None
            and self.receiver.alive()
        )

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
        if self.receiver is not None:
            self.receiver.close()
        if self.server is not None:
            self.server.stop()

    # ----- GUI ------------------------------------------------------------------------------------------------
    def _build_gui(self, server: viser.ViserServer) -> None:
        gui = server.gui
        gui.configure_theme(control_width="large", dark_mode=False)
        self.selector = gui.add_dropdown("Experiment", options=(AUTO, NONE), initial_value=AUTO)
        self.refresh = gui.add_button("Refresh list", icon=viser.Icon.REFRESH)
        self.status_md = gui.add_markdown("**No experiment running.**")
        self.metrics_md = gui.add_markdown("")
        self.stop_button = gui.add_button(
            "Stop experiment", color="red", icon=viser.Icon.PLAYER_STOP, disabled=True
        )
        self.stop_md = gui.add_markdown("")
        self.estop_button = gui.add_button(
            "E-stop (vent all hardware)", color="red", icon=viser.Icon.ALERT_OCTAGON
        )
        with gui.add_folder("Pressures (kPa)"):
            self.pressure_bars = [
                gui.add_progress_bar(0.0, color=c) for c in ("red", "orange", "blue", "cyan")
            ]
            self.pressure_md = gui.add_markdown("")
        # Start with two placeholder points: uPlot's x scale stays NaN forever when first built on no data.
        t0 = np.array([0.0, PLOT_WINDOW_S])
        nan2 = np.full(2, np.nan)
        series_u = (
            viser.uplot.Series(label="t (s)"),
            viser.uplot.Series(label="θ = u", stroke="#1f77b4", width=2),
            viser.uplot.Series(label="θ ref", stroke="#2ca02c", width=1, dash=(6.0, 4.0)),
        )
        series_v = (
            viser.uplot.Series(label="t (s)"),
            viser.uplot.Series(label="φ = v", stroke="#d62728", width=2),
            viser.uplot.Series(label="φ ref", stroke="#2ca02c", width=1, dash=(6.0, 4.0)),
        )
        scales: dict[str, viser.uplot.Scale] = {"x": {"time": False}, "y": {"range": [-1.8, 1.8]}}
        with gui.add_folder("Angles vs reference (rad)"):
            self.plot_u = gui.add_uplot((t0, nan2, nan2), series_u, title="θ (u)", scales=scales, aspect=2.0)
            self.plot_v = gui.add_uplot((t0, nan2, nan2), series_v, title="φ (v)", scales=scales, aspect=2.0)
        with gui.add_folder("Replay"):
            self.replay_md = gui.add_markdown("Select a finished experiment to replay it.")
            self.slider = gui.add_slider(
                "Time (s)", min=0.0, max=1.0, step=0.01, initial_value=0.0, disabled=True
            )
            self.play_button = gui.add_button("Play / pause", icon=viser.Icon.PLAYER_PLAY, disabled=True)
            self.speed = gui.add_dropdown("Speed", options=SPEEDS, initial_value="1×")

        self.selector.on_update(self._on_select)
        self.refresh.on_click(lambda _: self._refresh_list(force=True))
        self.stop_button.on_click(self._on_stop)
        self.estop_button.on_click(lambda _: self._on_estop())
        self.slider.on_update(self._on_slider)
        self.play_button.on_click(self._on_play)
        self.speed.on_update(self._on_speed)

    def _on_select(self, event: Any) -> None:
        if event.client is None:  # the list was refreshed programmatically
            return
        self.select(self._choice_map.get(self.selector.value, ("none", "")))

    def select(self, choice: tuple[str, str]) -> None:
        """Follow ``("auto", "")``, a live stream ``("live", id)``, a replay ``("replay", id)`` or ``("none", "")``."""
        with self._lock:
            if choice == self._selected:
                return
            self._selected = choice
            self._shown = ("", -1)
            self._replay = None
            if self.scene is not None:
                self.scene.reset_trail()
            if choice[0] == "replay":
                entry = next((e for e in self._finished if e.experiment_id == choice[1]), None)
                if entry is not None and self.catalog is not None:
                    try:
                        ts = self.catalog.load(entry)
                    except Exception as exc:  # a missing file, a bad CSV, the API down
                        self.replay_md.content = f"Cannot replay {entry.label}: {exc}"
                    else:
                        self._replay = _Replay(entry, ts, float(ts.t[0]) if len(ts.t) else 0.0)
                        self.slider.max = max(ts.duration, 0.01)
                        self.slider.value = 0.0  # type: ignore[misc]
                        self.replay_md.content = (
                            f"Replaying **{entry.label}** ({ts.duration:.1f} s, {len(ts.t)} steps)"
                        )
            replaying = self._replay is not None
            self.slider.disabled = not replaying
            self.play_button.disabled = not replaying

    def _on_stop(self, event: Any) -> None:
        with self._lock:
            stream = self._current_stream()
        if stream is None or stream.ended:
            return
        self.stop_md.content = self.cancel_job(stream.job_id)

    def _on_estop(self) -> None:
        self.stop_md.content = self.estop()

    def estop(self) -> str:
        """The e-stop through the REST API (``POST /api/v1/estop``), as the dashboard's button does."""
        if not self.api_base:
            return "E-stop: the service's API address is unknown."
        import httpx

        headers = {"Authorization": f"Bearer {self.api_token}"} if self.api_token else {}
        try:
            r = httpx.post(
                f"{self.api_base}/api/v1/estop",
                json={"reason": "e-stop from the live view"},
                headers=headers,
                timeout=5.0,
            )
        except httpx.HTTPError as exc:
            return f"E-stop failed: {exc}"
        if not r.is_success:
            return f"E-stop failed: HTTP {r.status_code}"
        runs = r.json().get("runs", [])
        acked = sum(1 for x in runs if x.get("acknowledged"))
        return (
            f"E-stop sent: {acked}/{len(runs)} hardware runs confirmed vented."
            if runs
            else "E-stop sent: no hardware run is active."
        )

    def cancel_job(self, job_id: str) -> str:
        """Ask the service to cancel ``job_id`` (through the REST API unless ``cancel`` was given)."""
        if self._cancel is not None:
            return self._cancel(job_id)
        if not self.api_base:
            return "Stop: the service's API address is unknown."
        import httpx

        headers = {"Authorization": f"Bearer {self.api_token}"} if self.api_token else {}
        try:
            r = httpx.post(f"{self.api_base}/api/v1/jobs/{job_id}/cancel", headers=headers, timeout=5.0)
        except httpx.HTTPError as exc:
            return f"Stop failed: {exc}"
        return f"Stop requested for job {job_id}." if r.is_success else f"Stop failed: HTTP {r.status_code}"

    def _on_slider(self, event: Any) -> None:
        if event.client is None:  # our own playback moved it
            return
        self.seek(float(self.slider.value))

    def seek(self, t: float) -> None:
        """Move the replay to ``t`` seconds from the experiment's start (the time slider)."""
        with self._lock:
            if self._replay is not None:
                self._replay.cursor = float(self._replay.ts.t[0]) + t
                self._shown = ("", -1)

    def play(self, playing: bool | None = None, speed: float | None = None) -> None:
        """Set the replay's speed (×) and play / pause it; ``playing=None`` toggles, unless only a speed is given
        (then it keeps playing or paused)."""
        with self._lock:
            r = self._replay
            if r is None:
                return
            if speed is not None:
                r.speed = speed
            if playing is None:
                want = r.playing if speed is not None else not r.playing
            else:
                want = playing
            if want and r.cursor >= r.ts.t[-1]:
                r.cursor = float(r.ts.t[0])  # play again from the start
                if self.scene is not None:
                    self.scene.reset_trail()
            r.playing = want

    def _on_play(self, event: Any) -> None:
        self.play()

    def _on_speed(self, event: Any) -> None:
        self.play(speed=float(self.speed.value.rstrip("×")))

    # ----- the render thread --------------------------------------------------------------------------------
    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        last = time.monotonic()
        while not self._stop.wait(max(0.0, period - (time.monotonic() - last))):
            now = time.monotonic()
            dt, last = now - last, now
            try:
                self.tick(dt)
            except Exception:  # never let one bad frame end the view
                log.exception("live view tick failed")

    def _current_stream(self) -> LiveStream | None:
        if self.receiver is None:
            return None
        kind, eid = self._selected
        if kind == "live":
            return self.receiver.get(eid)
        if kind == "auto":
            running = [s for s in self.receiver.snapshot() if s.state() == "running" and s.frame is not None]
            if running:
                return running[0]
            # Nothing running: stay on the experiment last shown, so its final frame is drawn and kept.
            return self.receiver.get(self._shown[0]) if self._shown[0] else None
        return None

    def tick(self, dt: float) -> None:
        """One render step: refresh the list (1 Hz), draw a new frame if there is one, update plots (10 Hz)."""
        now = time.monotonic()
        if now - self._last_list > 1.0:
            self._refresh_list()
        with self._lock:
            if self._replay is not None:
                self._tick_replay(dt)
            else:
                self._tick_live(now)

    def _tick_live(self, now: float) -> None:
        stream = self._current_stream()
        if stream is None:
            self.stop_button.disabled = True
            if self._selected[0] == "auto":
                _set_text(self.status_md, "**No experiment running.** The view follows the newest one.")
            elif self._selected[0] == "none":
                _set_text(self.status_md, "No experiment selected.")
            return
        state = stream.state()
        self.stop_button.disabled = state != "running"
        key = (stream.experiment_id, stream.version)
        if key != self._shown and stream.frame is not None:
            if self._shown[0] != stream.experiment_id and self.scene is not None:
                self.scene.reset_trail()
            self._shown = key
            self._draw(stream.frame)
        if stream.frame is not None:
            t = float(stream.frame.get("t", math.nan))
            _set_text(
                self.status_md,
                f"**{stream.experiment_id}** {stream.label} · {state} · t = {t:.2f} s · "
                f"{self._rate():.0f} Hz drawn · {stream.received} frames, {stream.dropped_by_sender} coalesced",
            )
        plot_key = (stream.experiment_id, stream.version)
        if now - self._last_plot > PLOT_PERIOD_S and plot_key != self._plotted:
            self._last_plot = now
            self._plotted = plot_key
            h = stream.history_arrays(PLOT_WINDOW_S)
            self._plot(h[:, 0], h[:, 1], h[:, 2], h[:, 3], h[:, 4])

    def _tick_replay(self, dt: float) -> None:
        r = self._replay
        assert r is not None
        t0, t_end = float(r.ts.t[0]), float(r.ts.t[-1])
        if r.playing:
            r.cursor = min(r.cursor + dt * r.speed, t_end)
            if r.cursor >= t_end:
                r.playing = False
            self.slider.value = round(r.cursor - t0, 2)  # type: ignore[misc]
        i = r.ts.index_at(r.cursor)
        self.stop_button.disabled = True
        _set_text(
            self.status_md,
            f"**Replay {r.entry.label}** · t = {r.cursor - t0:.2f} / {t_end - t0:.2f} s · "
            f"{'playing' if r.playing else 'paused'} at {r.speed:g}×",
        )
        key = (f"replay:{r.entry.experiment_id}", i)
        if key == self._shown:
            return
        self._shown = key
        self._draw(r.ts.frame(i))
        now = time.monotonic()
        if r.playing and now - self._last_plot < PLOT_PERIOD_S:
            return
        self._last_plot = now
        lo = r.ts.index_at(r.cursor - PLOT_WINDOW_S)
        q = r.ts.x_meas[lo : i + 1, 6:8]
        ref = r.ts.ref[lo : i + 1]
        tt = r.ts.t[lo : i + 1] - t0
        self._plot(tt, q[:, 0], q[:, 1], ref[:, 0], ref[:, 1])

    def _draw(self, frame: dict[str, Any]) -> None:
        if self.scene is None:
            return
        self.scene.show_frame(frame)
        self.frames_drawn += 1
        self._rate_t.append(time.monotonic())
        x = np.asarray(frame["x_meas"], dtype=float)
        for bar, p in zip(self.pressure_bars, x[:4], strict=True):
            bar.value = float(np.clip(p / P_MAX * 100.0, 0.0, 100.0))  # type: ignore[misc]
        _set_text(self.pressure_md, " · ".join(f"p{i + 1} {p:.0f}" for i, p in enumerate(x[:4])))
        metrics = dict(frame.get("metrics") or {})
        err = _tracking_error(frame)
        parts = [f"tracking error **{err:.3f} rad**"]
        if "step_time_ms" in metrics:
            parts.append(f"step time **{float(metrics['step_time_ms']):.1f} ms**")
        for k, v in metrics.items():
            if k not in ("step_time_ms", "tracking_error", "step") and isinstance(v, int | float):
                parts.append(f"{k} {float(v):.3g}")
        _set_text(self.metrics_md, " · ".join(parts))

    def _plot(
        self, t: np.ndarray, u: np.ndarray, v: np.ndarray, u_ref: np.ndarray, v_ref: np.ndarray
    ) -> None:
        if len(t) > PLOT_POINTS:  # decimate, keeping the newest sample
            idx = np.linspace(0, len(t) - 1, PLOT_POINTS).round().astype(int)
            t, u, v, u_ref, v_ref = t[idx], u[idx], v[idx], u_ref[idx], v_ref[idx]
        c = np.ascontiguousarray
        self.plot_u.data = (c(t, dtype=np.float64), c(u, dtype=np.float64), c(u_ref, dtype=np.float64))
        self.plot_v.data = (c(t, dtype=np.float64), c(v, dtype=np.float64), c(v_ref, dtype=np.float64))

    def _rate(self) -> float:
        now = time.monotonic()
        self._rate_t = [x for x in self._rate_t if now - x < 1.0]
        return float(len(self._rate_t))

    # ----- the experiment list --------------------------------------------------------------------------------
    def _refresh_list(self, force: bool = False) -> None:
        self._last_list = time.monotonic()
        due = force or self._last_list - self._last_catalog > 10.0
        if self.catalog is not None and due and not self._catalog_busy.is_set():
            # The catalog may ask the service's own REST API: never block the render thread on it.
            self._last_catalog = self._last_list
            self._catalog_busy.set()
            threading.Thread(target=self._list_finished, name="live-catalog", daemon=True).start()
        choices: dict[str, tuple[str, str]] = {AUTO: ("auto", ""), NONE: ("none", "")}
        streams = self.receiver.snapshot() if self.receiver is not None else []
        for s in streams:
            choices[f"live: {s.experiment_id} {s.label} ({s.state()})".replace("  ", " ")] = (
                "live",
                s.experiment_id,
            )
        for e in self._finished:
            choices[f"replay: {e.label}"] = ("replay", e.experiment_id)
        with self._lock:
            current = self._selected
            if tuple(choices) != tuple(self._choice_map):
                self._choice_map = choices
                label = next((k for k, v in choices.items() if v == current), None)
                self.selector.options = tuple(choices)
                if label is not None and self.selector.value != label:
                    self.selector.value = label  # type: ignore[misc]

    def _list_finished(self) -> None:
        try:
            assert self.catalog is not None
            self._finished = self.catalog.list_finished()
        except Exception:
            log.exception("listing finished experiments failed")
        finally:
            self._catalog_busy.clear()
        self._last_list = 0.0  # rebuild the selector on the next tick

    def choices(self) -> dict[str, tuple[str, str]]:
        """The selector's labels and what each selects (for tests and tools)."""
        with self._lock:
            return dict(self._choice_map)


def default_catalog(settings: Any) -> Catalog:
    """Finished experiments from the service's REST API, falling back to a scan of the artifacts folder."""
    scan = ArtifactCatalog(settings.artifacts_dir)
    if not settings.port:
        return scan
    return ApiCatalog(f"http://127.0.0.1:{settings.port}", settings.api_token, fallback=scan)
