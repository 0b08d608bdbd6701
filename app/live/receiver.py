"""Frame receiver of the service: a UDP socket on loopback and a thread that keeps the latest state per experiment.

Workers' :class:`app.live.publisher.FramePublisher` send JSON datagrams here. For each experiment the receiver
keeps the newest frame, a short history of angles and reference (for the plots and the trail), counters and
whether the stream ended. The view reads :meth:`FrameReceiver.snapshot` / :meth:`FrameReceiver.get`.

With a secret (the service's: ``$SOFTMPC_LIVE_SECRET`` by default) only datagrams signed with it are applied
(``app.live.publisher.verify``); the others are counted in ``rejected`` and dropped, so another local process
cannot make a run appear in the view or alter one.
"""

from __future__ import annotations

import json
import logging
import math
import os
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.live.publisher import ENV_SECRET, MAC_BYTES, MAC_PREFIX, verify

log = logging.getLogger(__name__)

#: A stream with no datagram for this long (s) is listed as "stale" rather than "running".
STALE_AFTER_S = 10.0
#: Ended or stale streams are forgotten after this long (s).
FORGET_AFTER_S = 600.0


#: Frames kept per stream for the dashboard's live plots: 20 s at the publisher's 60 frames/s.
PLOT_ROWS = 1200


def _num(value: Any) -> float | None:
    """A finite number, else None (JSON null)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return float(value)


def plot_row(seq: int, frame: dict[str, Any]) -> dict[str, Any]:
    """One row of the live plots from a runner frame: ``seq`` (the stream's frame number, from 1), ``t`` (s of
    run time), ``cost`` (the applied plan's predicted cost), ``u`` (p1..p4, kPa), ``step_time_ms`` (controller
    compute), ``plan_age_ms``, ``control_dt_ms`` and ``deadline_misses`` (the run's count so far); None where the
    frame lacks a value."""
    metrics = frame.get("metrics")
    m: dict[str, Any] = metrics if isinstance(metrics, dict) else {}
    u = frame.get("u")
    us = [_num(x) for x in u[:4]] if isinstance(u, list) else []
    misses = _num(m.get("deadline_misses"))
    return {
        "seq": seq,
        "t": _num(frame.get("t")),
        "cost": _num(m.get("cost")),
        "u": us + [None] * (4 - len(us)),
        "step_time_ms": _num(m.get("step_time_ms")),
        "plan_age_ms": _num(m.get("plan_age_ms")),
        "control_dt_ms": _num(m.get("control_dt_ms")),
        "deadline_misses": None if misses is None else int(misses),
    }


def _angles(value: Any) -> tuple[float, float]:
    """(u, v) from a state (8,), a pair (2,) or a trajectory's first row; NaN when absent."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return math.nan, math.nan
    if a.ndim == 2 and len(a):
        a = a[0]
    if a.shape == (8,):
        return float(a[6]), float(a[7])
    if a.shape == (2,):
        return float(a[0]), float(a[1])
    return math.nan, math.nan


@dataclass
class LiveStream:
    """What the service knows about one experiment's stream."""

    experiment_id: str
    job_id: str
    label: str = ""
    frame: dict[str, Any] | None = None
    version: int = 0
    received: int = 0
    dropped_by_sender: int = 0
    lost: int = 0
    last_seq: int = 0
    first_seen: float = field(default_factory=time.time)
    last_seen: float = field(default_factory=time.time)
    ended: bool = False
    status: str = "running"
    #: (t, u, v, u_ref, v_ref) of recent frames, s and rad.
    history: deque[tuple[float, float, float, float, float]] = field(
        default_factory=lambda: deque(maxlen=4000)
    )
    #: The dashboard's live plots (:func:`plot_row`): the last :data:`PLOT_ROWS` frames' rows, ``seq`` rising.
    rows: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=PLOT_ROWS))

    def state(self, now: float | None = None) -> str:
        """The state: running, stale (silent for STALE_AFTER_S) or the end status (finished, failed, ...)."""
        if self.ended:
            return self.status
        now = time.time() if now is None else now
        return "stale" if now - self.last_seen > STALE_AFTER_S else "running"

    def history_arrays(self, window_s: float | None = None) -> np.ndarray:
        """History as an array (N, 5) of (t, u, v, u_ref, v_ref), the last ``window_s`` seconds of t."""
        h = np.array(self.history, dtype=float).reshape(-1, 5)
        if window_s is not None and len(h):
            h = h[h[:, 0] >= h[-1, 0] - window_s]
        return h


class FrameReceiver:
    """Receives frame datagrams on ``host:port`` (port 0: any free port; read ``.port``); ``secret``: accept only
    datagrams signed with it (default ``$SOFTMPC_LIVE_SECRET``; unset: plain JSON)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, secret: str | bytes | None = None) -> None:
        self.secret = secret if secret is not None else (os.environ.get(ENV_SECRET) or None)
        self.rejected = 0
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._sock.bind((host, port))
        self._sock.settimeout(0.2)
        self.host = host
        self.port: int = self._sock.getsockname()[1]
        self._lock = threading.RLock()
        self._streams: dict[str, LiveStream] = {}
        self._stop = threading.Event()
        self._changed = threading.Condition(self._lock)
        self.datagrams = 0
        self.bad = 0
        #: called on the receiving thread after each frame is applied, with the stream and the frame (outside the
        #: lock; keep it quick: the Foxglove live stream, app/live/foxglove_ws.py); an exception is logged, once
        self.listeners: list[Callable[[LiveStream, dict[str, Any]], None]] = []
        self._listener_failed = False
        self._thread = threading.Thread(target=self._run, name="live-receiver", daemon=True)
        self._thread.start()

    @property
    def address(self) -> str:
        """``host:port`` for ``SOFTMPC_LIVE_ADDRESS``."""
        return f"{self.host}:{self.port}"

    def alive(self) -> bool:
        return self._thread.is_alive()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()

    # ----- reading -----------------------------------------------------------------------------------------
    def get(self, experiment_id: str) -> LiveStream | None:
        with self._lock:
            return self._streams.get(experiment_id)

    def plot_rows(self, experiment_id: str, since: int = 0) -> tuple[str, int, list[dict[str, Any]]]:
        """(the stream's state — ``none`` when no stream of ``experiment_id`` is known —, the newest seq, its plot
        rows with ``seq > since``), read under the lock; all rows when ``since`` is beyond the newest seq (the
        stream was restarted)."""
        with self._lock:
            s = self._streams.get(experiment_id)
            if s is None:
                return "none", 0, []
            if since > s.version:
                since = 0
            return s.state(), s.version, [r for r in s.rows if r["seq"] > since]

    def snapshot(self) -> list[LiveStream]:
        """All known streams, newest first (the objects are live; read, do not mutate)."""
        with self._lock:
            return sorted(self._streams.values(), key=lambda s: s.first_seen, reverse=True)

    def wait_for(self, predicate: Any, timeout: float) -> bool:
        """Block until ``predicate(receiver)`` is true or ``timeout`` s pass (for tests and tools)."""
        deadline = time.monotonic() + timeout
        with self._changed:
            while not predicate(self):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._changed.wait(min(left, 0.1))
            return True

    # ----- the receiving thread -----------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, _ = self._sock.recvfrom(65536)
            except TimeoutError:
                self._forget_old()
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            self.datagrams += 1
            if self.secret:
                payload = verify(data, self.secret)
                if payload is None:
                    self.rejected += 1  # unsigned or forged: never applied
                    continue
                data = payload
            elif data.startswith(MAC_PREFIX):
                data = data[len(MAC_PREFIX) + MAC_BYTES :]
            try:
                self.handle(json.loads(data))
            except (ValueError, TypeError, KeyError):
                self.bad += 1

    def handle(self, msg: dict[str, Any]) -> None:
        """Apply one decoded message (public so tests and in-process producers can feed it directly)."""
        if msg.get("v") != 1:
            raise ValueError("unsupported wire version")
        eid = str(msg["experiment_id"])
        kind = msg.get("kind")
        now = time.time()
        applied: tuple[LiveStream, dict[str, Any]] | None = None
        with self._changed:
            s = self._streams.get(eid)
            if s is None or (s.ended and kind == "hello"):
                s = LiveStream(eid, str(msg.get("job_id") or eid), label=str(msg.get("label") or ""))
                self._streams[eid] = s
            seq = int(msg.get("seq", 0))
            if s.last_seq and seq > s.last_seq + 1:
                s.lost += seq - s.last_seq - 1
            s.last_seq = max(s.last_seq, seq)
            s.last_seen = now
            s.dropped_by_sender = int(msg.get("dropped", 0))
            if kind == "frame" and isinstance(msg.get("frame"), dict):
                frame = msg["frame"]
                s.frame = frame
                s.received += 1
                s.version += 1
                t = float(frame.get("t", math.nan))
                u, v = _angles(frame.get("x_meas"))
                ur, vr = _angles(frame.get("ref"))
                if s.history and t < s.history[-1][0]:
                    s.history.clear()  # a rerun restarted the clock
                s.history.append((t, u, v, ur, vr))
                s.rows.append(plot_row(s.version, frame))
                applied = (s, frame)
            elif kind == "end":
                s.ended = True
                s.status = str(msg.get("status") or "finished")
            self._changed.notify_all()
        if applied is not None:
            for listener in list(self.listeners):
                try:
                    listener(*applied)
                except Exception:  # a viewer's failure never stops the receiver
                    if not self._listener_failed:
                        self._listener_failed = True
                        log.exception("live receiver: a frame listener failed (logged once)")

    def _forget_old(self) -> None:
        now = time.time()
        with self._lock:
            for eid in [e for e, s in self._streams.items() if now - s.last_seen > FORGET_AFTER_S]:
                del self._streams[eid]
