"""The live view of one service process: a viser server, the frame receiver and a render thread that draws, for
each connected browser, the experiment that browser follows at up to 60 Hz (or replays a finished one).

Selection is per client: viser gives each connected browser its own scene and GUI handles
(``client.scene``/``client.gui``), so every browser (and every experiment page's iframe) has its own panel and
its own joint scene. A panel has the experiment selector (default: follow the newest running experiment),
status, live metrics (tracking error, step time), a colour legend, pressure bars, uPlot plots of θ (u) and φ (v)
against the reference over the last seconds, a stop button that posts to the service's REST API
(``POST /api/v1/jobs/{id}/cancel``, as the dashboard does), the e-stop, and replay controls (time slider,
play/pause, speed) for finished experiments. The less used folders start folded and the panel is narrow, so it
does not cover the joint in an iframe.

The dashboard's experiment page asks for its experiment with :meth:`LiveView.follow_next` just before it
loads the iframe: the next browser to connect (within ``FOLLOW_HINT_S``) follows that experiment.

Without any connected browser a hidden panel (its GUI in a hidden folder, its scene under ``/_headless``, drawn
only while no browser is connected) keeps the same behaviour for tests and tools: ``view.scene``,
``view.select(...)``, ``view.status_md``… are the newest client's panel, or that one.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser
import viser.uplot

from app.live.monitor import ModelMonitor
from app.live.planner_panel import PlannerFolder
from app.live.receiver import FrameReceiver, LiveStream
from app.live.replay import ApiCatalog, ArtifactCatalog, Catalog, ReplayEntry, Timeseries
from app.live.scene import LEGEND, PLANNER_NAMES, JointGeometry, JointScene
from core.state import P_MAX

log = logging.getLogger(__name__)

AUTO = "auto: newest running"
NONE = "(no experiment)"
SPEEDS = ("0.25×", "0.5×", "1×", "2×", "4×", "10×")
PLOT_WINDOW_S = 10.0
#: The plots are redrawn at most this often (s), with at most PLOT_POINTS points each: ≈50 KB/s per client.
PLOT_PERIOD_S = 0.25
PLOT_POINTS = 250
#: A follow request (the experiment page's iframe) is given to the next browser that connects within this (s).
FOLLOW_HINT_S = 60.0  # a page loads its iframe at once; a loaded machine may take tens of seconds
#: The camera a browser starts with: the joint (≈0.21 m tall, bending up to ≈0.15 m sideways) fills the view.
CAMERA_POSITION = (0.24, -0.30, 0.22)
CAMERA_LOOK_AT = (0.0, 0.0, 0.10)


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


#: A coloured mark per legend entry (markdown carries no colours of its own); the planners' sampled paths by name.
LEGEND_MARKS = {
    "joint": "🟦",
    "reference": "🟩",
    "true": "🟧",
    "plan:": "🟪",
    "elite plans of NEMPC": "🟣",
    "elite plans of MPPI": "🟤",
    "elite plans of CEM": "⚫",
    "elite plans of predictive": "🔴",
    "tip": "🟨",
    "bellows": "🔵→🔴",
}


def _legend_markdown(planner: str | None = None) -> str:
    """The scene's colours in words; the sampled paths of ``planner`` (the one the followed run uses) marked as
    drawn now."""
    lines = []
    now = f"elite plans of {PLANNER_NAMES.get(planner or '', '?')}:"
    for _, text in LEGEND:
        mark = next((m for k, m in LEGEND_MARKS.items() if text.startswith(k)), "■")
        lines.append(
            f"{mark} **{text}** ← drawn now" if planner and text.startswith(now) else f"{mark} {text}"
        )
    return "  \n".join(lines)


class _Panel:
    """One browser's view: its scene, its GUI and what it follows. ``target`` is a viser ``ClientHandle`` (or, for
    the hidden panel used while no browser is connected, the server itself)."""

    def __init__(self, view: LiveView, target: Any, *, hidden: bool = False) -> None:
        self.view = view
        self.target = target
        self.hidden = hidden
        self.client_id: int | None = None if hidden else int(target.client_id)
        if hidden:  # a parent frame that hides the whole scene in any browser that connects later
            target.scene.add_frame("/_headless", show_axes=False, visible=False)
        self.scene = JointScene(target, view.geometry, root="/_headless" if hidden else "")
        self.selected: tuple[str, str] = ("auto", "")
        self.shown: tuple[str, int] = ("", -1)
        self.replay: _Replay | None = None
        self.last_plot = 0.0
        self.plotted: tuple[str, int] = ("", -1)
        self.choice_labels: tuple[str, ...] = ()
        self._build_gui(target.gui)

    # ----- GUI ------------------------------------------------------------------------------------------------
    def _build_gui(self, gui: Any) -> None:
        outer = gui.add_folder("(no browser)", visible=False) if self.hidden else None
        if outer is not None:
            outer.__enter__()
        try:
            self._build(gui)
        finally:
            if outer is not None:
                outer.__exit__(None, None, None)

    def _build(self, gui: Any) -> None:
        self.selector = gui.add_dropdown("Experiment", options=(AUTO, NONE), initial_value=AUTO)
        self.refresh = gui.add_button("Refresh list", icon=viser.Icon.REFRESH)
        self.status_md = gui.add_markdown("**No experiment running.**")
        self.metrics_md = gui.add_markdown("")
        self.stop_button = gui.add_button(
            "Stop experiment", color="red", icon=viser.Icon.PLAYER_STOP, disabled=True
        )
        self.stop_md = gui.add_markdown("")
        self.estop_button = gui.add_button("E-stop", color="red", icon=viser.Icon.ALERT_OCTAGON)
        # the followed run's planner, its main parameters, pause and pace (app/live/planner_panel.py)
        self.planner = PlannerFolder(gui, self.view.experiment_control)
        self.legend_planner: str | None = None
        with gui.add_folder("Legend", expand_by_default=False):
            self.legend_md = gui.add_markdown(_legend_markdown())
        with gui.add_folder("Pressures (kPa)", expand_by_default=False):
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
        with gui.add_folder("Angles vs reference (rad)", expand_by_default=False):
            self.plot_u = gui.add_uplot((t0, nan2, nan2), series_u, title="θ (u)", scales=scales, aspect=2.0)
            self.plot_v = gui.add_uplot((t0, nan2, nan2), series_v, title="φ (v)", scales=scales, aspect=2.0)
        self.monitor = ModelMonitor(gui)  # predicted vs measured over the last second (app/live/monitor.py)
        with gui.add_folder("Replay", expand_by_default=False):
            self.replay_md = gui.add_markdown("Select a finished experiment to replay it.")
            self.slider = gui.add_slider(
                "Time (s)", min=0.0, max=1.0, step=0.01, initial_value=0.0, disabled=True
            )
            self.play_button = gui.add_button("Play / pause", icon=viser.Icon.PLAYER_PLAY, disabled=True)
            self.speed = gui.add_dropdown("Speed", options=SPEEDS, initial_value="1×")

        self.selector.on_update(self._on_select)
        self.refresh.on_click(lambda _: self.view._refresh_list(force=True))
        self.stop_button.on_click(self._on_stop)
        self.estop_button.on_click(lambda _: self._on_estop())
        self.slider.on_update(self._on_slider)
        self.play_button.on_click(self._on_play)
        self.speed.on_update(self._on_speed)

    def set_choices(self, choices: dict[str, tuple[str, str]]) -> None:
        labels = tuple(choices)
        if labels == self.choice_labels:
            return
        self.choice_labels = labels
        label = next((k for k, v in choices.items() if v == self.selected), None)
        self.selector.options = labels
        if label is not None and self.selector.value != label:
            self.selector.value = label  # type: ignore[misc]

    def _on_select(self, event: Any) -> None:
        if event.client is None:  # the list was refreshed programmatically
            return
        self.select(self.view._choice_map.get(self.selector.value, ("none", "")))

    def select(self, choice: tuple[str, str]) -> None:
        view = self.view
        with view._lock:
            if choice == self.selected:
                return
            self.selected = choice
            # the selector names what this browser follows (set_choices does so only when the list changes)
            label = next((k for k, v in view._choice_map.items() if v == choice), None)
            if label is not None and self.selector.value != label:
                self.selector.value = label  # type: ignore[misc]
            self.shown = ("", -1)
            self.plotted = ("", -1)
            self.replay = None
            self.scene.reset_trail()
            if choice[0] == "replay":
                entry = next((e for e in view._finished if e.experiment_id == choice[1]), None)
                if entry is not None and view.catalog is not None:
                    try:
                        ts = view.catalog.load(entry)
                    except Exception as exc:  # a missing file, a bad CSV, the API down
                        self.replay_md.content = f"Cannot replay {entry.label}: {exc}"
                    else:
                        self.replay = _Replay(entry, ts, float(ts.t[0]) if len(ts.t) else 0.0)
                        self.slider.max = max(ts.duration, 0.01)
                        self.slider.value = 0.0  # type: ignore[misc]
                        self.replay_md.content = (
                            f"Replaying **{entry.label}** ({ts.duration:.1f} s, {len(ts.t)} steps)"
                        )
            replaying = self.replay is not None
            self.slider.disabled = not replaying
            self.play_button.disabled = not replaying

    def _on_stop(self, event: Any) -> None:
        with self.view._lock:
            stream = self.current_stream()
        if stream is None or stream.ended:
            return
        self.stop_md.content = self.view.cancel_job(stream.job_id)

    def _on_estop(self) -> None:
        self.stop_md.content = self.view.estop()

    def _on_slider(self, event: Any) -> None:
        if event.client is None:  # our own playback moved it
            return
        self.seek(float(self.slider.value))

    def seek(self, t: float) -> None:
        with self.view._lock:
            if self.replay is not None:
                self.replay.cursor = float(self.replay.ts.t[0]) + t
                self.shown = ("", -1)

    def play(self, playing: bool | None = None, speed: float | None = None) -> None:
        with self.view._lock:
            r = self.replay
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
                self.scene.reset_trail()
            r.playing = want

    def _on_play(self, event: Any) -> None:
        self.play()

    def _on_speed(self, event: Any) -> None:
        self.play(speed=float(self.speed.value.rstrip("×")))

    # ----- drawing --------------------------------------------------------------------------------------------
    def current_stream(self) -> LiveStream | None:
        receiver = self.view.receiver
        if receiver is None:
            return None
        kind, eid = self.selected
        if kind == "live":
            return receiver.get(eid)
        if kind == "auto":
            running = [s for s in receiver.snapshot() if s.state() == "running" and s.frame is not None]
            if running:
                return running[0]
            # Nothing running: stay on the experiment last shown, so its final frame is drawn and kept.
            return receiver.get(self.shown[0]) if self.shown[0] else None
        return None

    def tick(self, dt: float, now: float) -> None:
        if self.replay is not None:
            self._tick_replay(dt)
        else:
            self._tick_live(now)
        if self.replay is not None or self.current_stream() is None:
            self.planner.follow(None, False)

    def _tick_live(self, now: float) -> None:
        stream = self.current_stream()
        if stream is None:
            self.stop_button.disabled = True
            if self.selected[0] == "auto":
                _set_text(self.status_md, "**No experiment running.** The view follows the newest one.")
            elif self.selected[0] == "live":
                _set_text(self.status_md, f"Waiting for experiment **{self.selected[1]}** to stream…")
            elif self.selected[0] == "none":
                _set_text(self.status_md, "No experiment selected.")
            return
        state = stream.state()
        self.stop_button.disabled = state != "running"
        self.planner.follow(stream.experiment_id, not stream.ended)  # a paused run goes stale, not ended
        key = (stream.experiment_id, stream.version)
        if key != self.shown and stream.frame is not None:
            if self.shown[0] != stream.experiment_id:
                self.scene.reset_trail()
            self.shown = key
            self._draw(stream.frame)
        if stream.frame is not None:
            t = float(stream.frame.get("t", math.nan))
            following = "following the newest · " if self.selected[0] == "auto" else ""
            _set_text(
                self.status_md,
                f"**{stream.experiment_id}** {stream.label} · {state} · t = {t:.2f} s · {following}"
                f"{self.view._rate():.0f} Hz drawn · {stream.received} frames, "
                f"{stream.dropped_by_sender} coalesced",
            )
        plot_key = (stream.experiment_id, stream.version)
        if now - self.last_plot > PLOT_PERIOD_S and plot_key != self.plotted:
            self.last_plot = now
            self.plotted = plot_key
            h = stream.history_arrays(PLOT_WINDOW_S)
            self._plot(h[:, 0], h[:, 1], h[:, 2], h[:, 3], h[:, 4])

    def _tick_replay(self, dt: float) -> None:
        r = self.replay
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
        if key == self.shown:
            return
        self.shown = key
        self._draw(r.ts.frame(i))
        now = time.monotonic()
        if r.playing and now - self.last_plot < PLOT_PERIOD_S:
            return
        self.last_plot = now
        lo = r.ts.index_at(r.cursor - PLOT_WINDOW_S)
        q = r.ts.x_meas[lo : i + 1, 6:8]
        ref = r.ts.ref[lo : i + 1]
        tt = r.ts.t[lo : i + 1] - t0
        self._plot(tt, q[:, 0], q[:, 1], ref[:, 0], ref[:, 1])

    def _draw(self, frame: dict[str, Any]) -> None:
        self.scene.show_frame(frame)
        self.monitor.on_frame(frame)
        self.view._drawn()
        x = np.asarray(frame["x_meas"], dtype=float)
        for bar, p in zip(self.pressure_bars, x[:4], strict=True):
            bar.value = float(np.clip(p / P_MAX * 100.0, 0.0, 100.0))  # type: ignore[misc]
        _set_text(self.pressure_md, " · ".join(f"p{i + 1} {p:.0f}" for i, p in enumerate(x[:4])))
        metrics = dict(frame.get("metrics") or {})
        err = _tracking_error(frame)
        parts = [f"tracking error **{err:.3f} rad**"]
        planner = metrics.get("planner")
        if isinstance(planner, str):  # which planner and settings version produced this frame
            parts.insert(0, f"planner **{PLANNER_NAMES.get(planner, planner)}**")
            if isinstance(metrics.get("settings_version"), int):
                parts.insert(1, f"settings **v{metrics['settings_version']}**")
            if planner != self.legend_planner:
                self.legend_planner = planner
                _set_text(self.legend_md, _legend_markdown(planner))
        self.planner.on_frame(metrics)
        if "step_time_ms" in metrics:
            parts.append(f"step time **{float(metrics['step_time_ms']):.1f} ms**")
        # real time (docs/realtime.md): plan age, latency and deadline misses, named as an operator reads them
        for key, label in (("plan_age_ms", "plan age"), ("latency_ms", "latency")):
            if isinstance(metrics.get(key), int | float):
                parts.append(f"{label} **{float(metrics[key]):.0f} ms**")
        if isinstance(metrics.get("deadline_misses"), int | float):
            parts.append(f"deadline misses **{float(metrics['deadline_misses']):.0f}**")
        shown = ("step_time_ms", "tracking_error", "step", "plan_age_ms", "latency_ms", "deadline_misses",
                 "settings_version", "control_dt_ms")  # fmt: skip
        for k, v in metrics.items():
            if k not in shown and isinstance(v, int | float):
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


class LiveView:
    """Owns the viser server and one :class:`_Panel` per connected browser. ``start()`` once, ``stop()`` at
    shutdown.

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
        self.receiver: FrameReceiver | None = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._choice_map: dict[str, tuple[str, str]] = {}
        self._finished: list[ReplayEntry] = []
        self._last_list = 0.0
        self._last_catalog = -1e9
        self._catalog_busy = threading.Event()
        self._rate_t: list[float] = []
        self._headless: _Panel | None = None
        self._panels: dict[int, _Panel] = {}
        self._hints: deque[tuple[float, str]] = deque(maxlen=32)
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
        self.server.scene.set_up_direction("+z")
        # Frame the joint (≈0.2 m tall) rather than viser's default metre-scale view; a narrow panel.
        self.server.initial_camera.position = CAMERA_POSITION
        self.server.initial_camera.look_at = CAMERA_LOOK_AT
        self.server.gui.configure_theme(control_width="small", dark_mode=False)
        self._headless = _Panel(self, self.server, hidden=True)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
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

    # ----- clients --------------------------------------------------------------------------------------------
    def _on_connect(self, client: viser.ClientHandle) -> None:
        client.camera.position = CAMERA_POSITION
        client.camera.look_at = CAMERA_LOOK_AT
        panel = _Panel(self, client)
        with self._lock:
            self._panels[panel.client_id or 0] = panel
            panel.set_choices(self._choice_map)
            hint = self._take_hint()
        if hint is not None:
            panel.select(self._choice_for(hint))

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._panels.pop(int(client.client_id), None)

    def follow_next(self, experiment_id: str) -> None:
        """The next browser to connect (within ``FOLLOW_HINT_S``) follows experiment ``experiment_id`` (live while
        it streams, else its replay): the dashboard's experiment page calls this just before loading its iframe."""
        with self._lock:
            self._hints.append((time.monotonic(), str(experiment_id)))

    def _take_hint(self) -> str | None:
        now = time.monotonic()
        while self._hints:
            t, eid = self._hints.popleft()
            if now - t <= FOLLOW_HINT_S:
                return eid
        return None

    def _choice_for(self, experiment_id: str) -> tuple[str, str]:
        """Live while the receiver knows the stream (or none is finished with that id), else its replay."""
        if self.receiver is not None and self.receiver.get(experiment_id) is not None:
            return ("live", experiment_id)
        replay = next(
            (e for e in self._finished if e.experiment_id.rsplit("/", 1)[-1] == experiment_id), None
        )
        return ("replay", replay.experiment_id) if replay is not None else ("live", experiment_id)

    def panels(self) -> dict[int, _Panel]:
        """The connected browsers' panels by viser client id (for tests and tools)."""
        with self._lock:
            return dict(self._panels)

    def _primary(self) -> _Panel:
        """The newest connected browser's panel, else the hidden one."""
        with self._lock:
            if self._panels:
                return self._panels[max(self._panels)]
        assert self._headless is not None, "LiveView not started"
        return self._headless

    def _active(self) -> list[_Panel]:
        with self._lock:
            panels = list(self._panels.values())
        if not panels and self._headless is not None:
            return [self._headless]
        return panels

    # The newest browser's handles (or the hidden panel's), as tests and tools address "the" view.
    scene = property(lambda self: self._primary().scene)
    selector = property(lambda self: self._primary().selector)
    status_md = property(lambda self: self._primary().status_md)
    metrics_md = property(lambda self: self._primary().metrics_md)
    legend_md = property(lambda self: self._primary().legend_md)
    stop_button = property(lambda self: self._primary().stop_button)
    stop_md = property(lambda self: self._primary().stop_md)
    estop_button = property(lambda self: self._primary().estop_button)
    pressure_bars = property(lambda self: self._primary().pressure_bars)
    plot_u = property(lambda self: self._primary().plot_u)
    plot_v = property(lambda self: self._primary().plot_v)
    replay_md = property(lambda self: self._primary().replay_md)
    slider = property(lambda self: self._primary().slider)
    play_button = property(lambda self: self._primary().play_button)
    speed = property(lambda self: self._primary().speed)

    def select(self, choice: tuple[str, str]) -> None:
        """Make the newest browser (or the hidden panel) follow ``("auto", "")``, a live stream ``("live", id)``,
        a replay ``("replay", id)`` or ``("none", "")``. Other browsers keep what they follow."""
        self._primary().select(choice)

    def seek(self, t: float) -> None:
        """Move the (newest browser's) replay to ``t`` seconds from the experiment's start."""
        self._primary().seek(t)

    def play(self, playing: bool | None = None, speed: float | None = None) -> None:
        """Set the replay's speed (×) and play / pause it; ``playing=None`` toggles, unless only a speed is given
        (then it keeps playing or paused)."""
        self._primary().play(playing, speed)

    # ----- actions --------------------------------------------------------------------------------------------
    def estop(self) -> str:
        """The e-stop through the REST API (``POST /api/v1/estop``), as the dashboard's button does: it vents
        every hardware run and cancels every simulated experiment."""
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
        body = r.json()
        runs = body.get("runs", [])
        cancelled = body.get("cancelled", [])
        acked = sum(1 for x in runs if x.get("acknowledged"))
        parts = [
            f"E-stop sent: {acked}/{len(runs)} hardware runs confirmed vented."
            if runs
            else "E-stop sent: no hardware run is active."
        ]
        if cancelled:
            names = ", ".join(str(c.get("name") or c.get("job_id")) for c in cancelled)
            parts.append(f"Cancelled {len(cancelled)} simulated experiment(s): {names}.")
        return " ".join(parts)

    def experiment_control(
        self, experiment_id: str, body: dict[str, Any] | None
    ) -> tuple[int, dict[str, Any]]:
        """One request to a running experiment's control channel through the REST API: ``GET
        /api/v1/experiments/{id}/control`` (``body`` None) or ``POST`` of ``body``. Returns (status, JSON body);
        status 0 where the service's address is unknown."""
        if not self.api_base:
            return 0, {"detail": "the service's API address is unknown"}
        import httpx

        headers = {"Authorization": f"Bearer {self.api_token}"} if self.api_token else {}
        url = f"{self.api_base}/api/v1/experiments/{experiment_id}/control"
        r = (
            httpx.get(url, headers=headers, timeout=10.0)
            if body is None
            else httpx.post(url, json=body, headers=headers, timeout=30.0)  # the worker answers within 15 s
        )
        try:
            data = r.json()
        except ValueError:
            data = {"detail": r.text[:200]}
        return r.status_code, data if isinstance(data, dict) else {"detail": str(data)}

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
        return self._primary().current_stream()

    def tick(self, dt: float) -> None:
        """One render step: refresh the list (1 Hz), then for each browser draw a new frame of what it follows
        if there is one and update its plots (≤ 4 Hz)."""
        now = time.monotonic()
        if now - self._last_list > 1.0:
            self._refresh_list()
        for panel in self._active():
            with self._lock:
                if panel.client_id is not None and panel.client_id not in self._panels:
                    continue  # disconnected meanwhile
                try:
                    panel.tick(dt, now)
                except Exception:  # one browser's failure (e.g. it just went away) must not stop the others
                    log.debug("live view: a panel's tick failed", exc_info=True)

    def _drawn(self) -> None:
        self.frames_drawn += 1
        self._rate_t.append(time.monotonic())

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
            self._choice_map = choices
            panels = [*self._panels.values(), *([self._headless] if self._headless else [])]
            for panel in panels:
                try:
                    panel.set_choices(choices)
                except Exception:
                    log.debug("live view: updating a panel's list failed", exc_info=True)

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
