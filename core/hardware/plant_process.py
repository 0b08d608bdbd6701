"""A simulated plant stepped in wall-clock time in its own process: :class:`ProcessClockPlant`.

:class:`~core.hardware.realtime.WallClockPlant` steps a plant on a thread of the controller's process, so the
plant's Python (the rig's RK4 at 1 kHz, ≈ 0.17 ms per simulated ms) and the planner share one interpreter lock
and the same cores' time slices. Here the plant runs in a spawned child process — a WallClockPlant there —
as a robot runs beside its controller: the child publishes every sensor state over a pipe, the parent's receiver
thread stamps its arrival (``Measurement.t_recv``, this process's ``time.monotonic()``) and keeps the newest;
a command is sent with its send time, and takes effect in the child at the plant time of that send (Linux's
monotonic clock is one clock for every process). Same API as :class:`~core.hardware.realtime.WallClockPlant`
(the real-time loop cannot tell them apart), same timing definitions (docs/realtime.md).

The plant is pickled into the child (``spawn``): every plant of this project is (the rig, the analytical plant,
a learned plant with its network). The child ends when the clock stops (``stop_clock``), when the parent closes
the pipe, or with the parent (a daemon process).
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import threading
import time
from typing import Any

import numpy as np

from core.hardware.realtime import ClockedPlant, Measurement, Sent, WallClockPlant
from core.parallel import flush_denormals
from core.plants.base import Plant, Sample
from core.state import clamp_pressure

#: How long the parent waits for the child to start and publish its first state (s; spawn imports torch).
START_TIMEOUT_S = 120.0


def _serve(conn: Any, plant: Plant, sensor_dt: float | None, x0: np.ndarray | None, seed: int | None) -> None:
    """The child: a WallClockPlant over ``plant``, its states forwarded to the parent, its commands taken in."""
    flush_denormals()  # a rig's decaying states reach subnormal floats: each then costs 10–100× (core.parallel)
    send_lock = threading.Lock()

    def send(msg: tuple[Any, ...]) -> None:
        with send_lock:
            conn.send(msg)

    try:
        wc = WallClockPlant(plant, sensor_dt=sensor_dt)

        def forward(m: Measurement, slip: float) -> None:
            send(("state", m.seq, m.t, m.x, m.truth, slip))

        first = wc.reset(x0, seed=seed)
        wc.on_publish = forward
        send(("ready", first, wc.describe(), wc.latest()))
    except BaseException as exc:  # reported to the parent, which raises it
        send(("error", f"{type(exc).__name__}: {exc}"))
        return
    try:
        while True:
            try:
                msg = conn.recv()
            except EOFError:
                break
            if msg[0] == "u":
                _, t_send, u = msg
                wc.actuate(u, state_seq=0, hold_s=0.0, t_send=t_send)
            elif msg[0] == "stop":
                break
            if wc.error is not None:
                send(("error", f"{type(wc.error).__name__}: {wc.error}"))
                break
    finally:
        wc.on_publish = None
        wc.stop_clock()
        with contextlib.suppress(BrokenPipeError, OSError):
            send(("stats", wc.stats()))
        plant.close()


class ProcessClockPlant(ClockedPlant):
    """``plant`` stepped in wall-clock time in its own process (module docstring); the API of
    :class:`~core.hardware.realtime.WallClockPlant`. ``sensor_dt``: the child's publishing period (default: the
    plant's dt, at least 2.5 ms)."""

    def __init__(self, plant: Plant, *, sensor_dt: float | None = None) -> None:
        self.inner = plant
        self.kind = plant.kind
        self.dt = float(plant.dt)
        self.sensor_dt = sensor_dt
        self._lock = threading.Lock()
        self._new = threading.Condition(self._lock)
        self._send_lock = threading.Lock()
        self._proc: Any = None
        self._conn: Any = None
        self._rx: threading.Thread | None = None
        self._latest: Measurement | None = None
        self._describe: dict[str, object] = {}
        self._stats: dict[str, Any] = {}
        self._slip = 0.0
        self._t0 = 0.0
        self._u = np.full(4, 8.0)
        self.error: str | None = None
        #: (t_send monotonic, nan: the child applies it at its send time, u) of every command sent
        self.command_log: list[tuple[float, float, np.ndarray]] = []

    # ------------------------------------------------------------------ Plant API
    def reset(self, x0: np.ndarray | None = None, *, seed: int | None = None) -> Sample:
        """Stop a running child, start a new one on the plant as it is here, and return its first state."""
        self.stop_clock()
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(
            target=_serve, args=(child, self.inner, self.sensor_dt, x0, seed), daemon=True, name="plant-clock"
        )
        proc.start()
        child.close()
        if not parent.poll(START_TIMEOUT_S):
            proc.kill()
            raise RuntimeError(f"plant process: no first state within {START_TIMEOUT_S:.0f} s")
        try:
            msg = parent.recv()
        except EOFError:
            proc.join(timeout=5)
            raise RuntimeError(
                f"plant process exited before its first state (exit code {proc.exitcode})"
            ) from None
        if msg[0] != "ready":
            proc.join(timeout=5)
            raise RuntimeError(f"plant process failed to start: {msg[1]}")
        _, first, self._describe, m0 = msg
        with self._lock:
            self._latest = Measurement(m0.seq, m0.t, m0.x, time.monotonic(), m0.truth)
            self._u = clamp_pressure(np.asarray(first.x[:4], dtype=float))
            self.command_log = []
            self._slip, self._stats, self.error = 0.0, {}, None
        self._proc, self._conn, self._t0 = proc, parent, time.monotonic()
        self._rx = threading.Thread(target=self._receive, name="plant-clock-rx", daemon=True)
        self._rx.start()
        return first

    def describe(self) -> dict[str, object]:
        d = dict(self._describe or self.inner.describe())
        clock = dict(d.get("wall_clock", {}) or {})  # type: ignore[call-overload]
        d["wall_clock"] = {**clock, "process": True}
        return d

    # ------------------------------------------------------------------ real-time API
    def latest(self) -> Measurement:
        """The newest state received (raises the child's error, if it failed)."""
        if self.error is not None:
            raise RuntimeError(f"plant process failed: {self.error}")
        m = self._latest
        if m is None:
            raise RuntimeError("latest() before reset()")
        return m

    def wait_newer(self, seq: int, timeout: float) -> Measurement | None:
        """The newest state once its seq exceeds ``seq``; None after ``timeout`` s."""
        end = time.monotonic() + timeout
        with self._lock:
            while (self._latest is None or self._latest.seq <= seq) and self.error is None:
                left = end - time.monotonic()
                if left <= 0 or self._conn is None:
                    return None
                self._new.wait(left)
        return self.latest()

    def actuate(self, u: np.ndarray, *, state_seq: int, hold_s: float, deadline: float | None = None) -> Sent:
        """Send ``u`` (4,) kPa (clamped to 8–400) now; it takes effect at the plant time of its send."""
        v = clamp_pressure(np.asarray(u, dtype=float).reshape(4))
        conn = self._conn
        if conn is None:
            raise RuntimeError("actuate() before reset()")
        with self._send_lock:
            now = time.monotonic()
            conn.send(("u", now, v))
        self._u = v
        self.command_log.append((now, math.nan, v.copy()))
        return Sent(v, now)

    def stop_clock(self) -> None:
        """Stop the child's clock and the child (its last statistics are kept for :meth:`stats`)."""
        conn, proc = self._conn, self._proc
        self._conn = None
        if conn is not None:
            with contextlib.suppress(BrokenPipeError, OSError), self._send_lock:
                conn.send(("stop",))
        if self._rx is not None and self._rx is not threading.current_thread():
            self._rx.join(timeout=5.0)
        self._rx = None
        if proc is not None:
            proc.join(timeout=5.0)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=2.0)
        if conn is not None:
            conn.close()
        self._proc = None
        with self._lock:
            self._new.notify_all()

    def close(self) -> None:
        self.stop_clock()
        self.inner.close()

    def stats(self) -> dict[str, Any]:
        """The child's clock statistics (states, slip_s, realtime_factor) and the child's pid."""
        if self._stats:
            return {**self._stats, "process": True}
        wall = time.monotonic() - self._t0
        m = self._latest
        return {
            "states": 0 if m is None else m.seq,
            "slip_s": self._slip,
            "realtime_factor": (wall - self._slip) / wall if wall > 0 else 1.0,
            "process": True,
        }

    @property
    def pid(self) -> int | None:
        """The child process's pid while it runs."""
        return None if self._proc is None else int(self._proc.pid)

    # ------------------------------------------------------------------ the receiver
    def _receive(self) -> None:
        conn = self._conn
        assert conn is not None
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break
            kind = msg[0]
            if kind == "state":
                _, seq, t, x, truth, slip = msg
                m = Measurement(seq, t, x, time.monotonic(), truth)
                with self._lock:
                    self._latest, self._slip = m, slip
                    self._new.notify_all()
            elif kind == "stats":
                self._stats = dict(msg[1])
                break
            elif kind == "error":
                with self._lock:
                    self.error = str(msg[1])
                    self._new.notify_all()
                break


__all__ = ["ProcessClockPlant"]
