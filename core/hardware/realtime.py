"""Plants in wall-clock time: what the real-time experiment loop talks to (see docs/realtime.md).

A *real-time plant* advances on its own (a robot does; :class:`WallClockPlant` steps a simulated plant on its
own thread in wall-clock time), so the loop never steps it: it reads the newest measured state
(:meth:`RealtimePlant.latest`, a :class:`Measurement` with the state's ``seq`` and its arrival on the lab's
monotonic clock) and sends commands (:meth:`RealtimePlant.actuate`, which returns when the command left, as a
:class:`Sent`). :class:`core.hardware.plant.HardwarePlant` implements the same methods over the network.

Clocks: ``Measurement.t`` is the plant's (the robot's) clock, shifted to 0 at ``reset``; ``t_recv`` and
``Sent.t_send`` are ``time.monotonic()`` of this process. The two are never mixed in one difference.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from core.plants.base import Plant, Sample
from core.state import clamp_pressure


@dataclass(frozen=True)
class Measurement:
    """One measured state as the lab received it.

    seq: the state's sequence number (increasing by one per state sent); t: its timestamp on the plant's clock
    (s, 0 at reset); x: (8,) measured state ``[kPa x4, rad/s x2, rad x2]``; t_recv: its arrival (s,
    ``time.monotonic()``); truth: (8,) the true state at ``t`` where the plant has one (evaluation only), else None.
    """

    seq: int
    t: float
    x: np.ndarray
    t_recv: float
    truth: np.ndarray | None = None


@dataclass(frozen=True)
class Sent:
    """A command that left: u (4,) kPa as sent (after clamping / the safety layer); t_send: ``time.monotonic()``."""

    u: np.ndarray
    t_send: float


@runtime_checkable
class RealtimePlant(Protocol):
    """What the real-time loop needs of a plant that advances by itself in wall-clock time."""

    dt: float

    def reset(self, x0: np.ndarray | None = None, *, seed: int | None = None) -> Sample: ...

    def latest(self) -> Measurement: ...

    def wait_newer(self, seq: int, timeout: float) -> Measurement | None: ...

    def actuate(
        self, u: np.ndarray, *, state_seq: int, hold_s: float, deadline: float | None = None
    ) -> Sent: ...

    def describe(self) -> dict[str, object]: ...


def is_realtime(plant: object) -> bool:
    """True for plants that advance by themselves (a robot, a :class:`WallClockPlant`)."""
    return callable(getattr(plant, "latest", None)) and callable(getattr(plant, "actuate", None))


class ClockedPlant(Plant):
    """What a plant on the wall clock answers from its newest measurement (``_latest``, ``latest()``) and its last
    command (``_u``): the Plant API over the real-time one (:class:`WallClockPlant`,
    :class:`~core.hardware.plant_process.ProcessClockPlant`)."""

    _latest: Measurement | None
    _u: np.ndarray

    def latest(self) -> Measurement:
        raise NotImplementedError

    def actuate(self, u: np.ndarray, *, state_seq: int, hold_s: float, deadline: float | None = None) -> Sent:
        raise NotImplementedError

    def step(self, u: np.ndarray, duration: float) -> Sample:
        """Send ``u`` now and hold it ``duration`` s of wall time; return the newest sample."""
        m = self.latest()
        sent = self.actuate(u, state_seq=m.seq, hold_s=duration)
        left = sent.t_send + duration - time.monotonic()
        if left > 0:
            time.sleep(left)
        return self.measure()

    def measure(self) -> Sample:
        m = self.latest()
        return Sample(m.t, m.x, self._u.copy())

    def drain_samples(self) -> list[Sample]:
        return [self.measure()]

    def ground_truth(self) -> np.ndarray | None:
        m = self._latest
        return None if m is None or m.truth is None else m.truth.copy()

    @property
    def t(self) -> float:
        m = self._latest
        return 0.0 if m is None else m.t


class WallClockPlant(ClockedPlant):
    """A simulated plant (analytical, rig, learned) stepped in wall-clock time on its own thread.

    Every ``sensor_dt`` s (default: the plant's dt, at least 2.5 ms = the paper robot's 400 Hz) the thread advances
    the plant to the wall clock and publishes its newest sensor sample as a :class:`Measurement`. A command takes
    effect at its send time (rounded to the plant's dt), held until the next one (zero-order hold). A plant that
    computes slower than real time makes its clock slip (``slip_s`` in :meth:`stats`) instead of piling up work,
    as the robot emulator does.
    """

    def __init__(self, plant: Plant, *, sensor_dt: float | None = None) -> None:
        if isinstance(plant, WallClockPlant) or is_realtime(plant):
            raise ValueError("plant: already runs in wall-clock time")
        self.inner = plant
        self.kind = plant.kind
        self.dt = float(plant.dt)
        self.sensor_dt = float(sensor_dt) if sensor_dt is not None else max(self.dt, 1 / 400)
        if not self.sensor_dt > 0 or not math.isfinite(self.sensor_dt):
            raise ValueError(f"sensor_dt: {sensor_dt!r} is not a positive number of seconds")
        self._lock = threading.Lock()
        self._new = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._latest: Measurement | None = None
        self._seq = 0
        self._u = np.full(4, 8.0)
        self._pending: list[tuple[float, np.ndarray]] = []  # (plant time it takes effect, u)
        self._t0 = 0.0
        self._t_origin = 0.0
        self.slip_s = 0.0
        self.error: BaseException | None = None
        #: (t_send monotonic, plant time it took effect, u) of every command, for tests and records
        self.command_log: list[tuple[float, float, np.ndarray]] = []
        #: called with each published measurement and the clock's slip (s), on the stepping thread
        self.on_publish: Callable[[Measurement, float], None] | None = None

    # ------------------------------------------------------------------ Plant API
    def reset(self, x0: np.ndarray | None = None, *, seed: int | None = None) -> Sample:
        """Stop the clock, reset the plant, publish its first state and start the clock again."""
        self.stop_clock()
        sample = self.inner.reset(x0, seed=seed)
        self.inner.drain_samples()
        with self._lock:
            self._u = clamp_pressure(np.asarray(sample.x[:4], dtype=float))
            self._pending = []
            self.command_log = []
            self._seq = 0
            self.slip_s = 0.0
            self.error = None
            self._t_origin = float(self.inner.t)
            self._publish(sample)
        self._stop.clear()
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._loop, name="wall-clock-plant", daemon=True)
        self._thread.start()
        return sample

    def describe(self) -> dict[str, object]:
        return {**self.inner.describe(), "wall_clock": {"sensor_dt": self.sensor_dt}}

    # ------------------------------------------------------------------ real-time API
    def latest(self) -> Measurement:
        """The newest published state (raises the stepping thread's error, if it failed)."""
        if self.error is not None:
            raise RuntimeError(f"wall-clock plant failed: {self.error!r}") from self.error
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
                if left <= 0 or self._stop.is_set():
                    return None
                self._new.wait(left)
        return self.latest()

    def actuate(
        self,
        u: np.ndarray,
        *,
        state_seq: int,
        hold_s: float,
        deadline: float | None = None,
        t_send: float | None = None,
    ) -> Sent:
        """Send ``u`` (4,) kPa (clamped to 8–400) now; it takes effect at the plant time of its send (``t_send``,
        ``time.monotonic()``: when it was sent from another process; default: now)."""
        v = clamp_pressure(np.asarray(u, dtype=float).reshape(4))
        with self._lock:
            now = time.monotonic() if t_send is None else float(t_send)
            t_eff = now - self._t0 - self.slip_s + self._t_origin
            self._pending.append((t_eff, v))
            self.command_log.append((now, t_eff, v.copy()))
        return Sent(v, now)

    def stop_clock(self) -> None:
        """Stop the stepping thread (the inner plant stays open)."""
        self._stop.set()
        with self._lock:
            self._new.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._thread = None

    def close(self) -> None:
        self.stop_clock()
        self.inner.close()

    def stats(self) -> dict[str, Any]:
        wall = time.monotonic() - self._t0
        return {
            "states": self._seq,
            "slip_s": self.slip_s,
            "realtime_factor": (wall - self.slip_s) / wall if wall > 0 else 1.0,
        }

    # ------------------------------------------------------------------ the clock
    def _publish(self, sample: Sample) -> None:  # under the lock
        self._seq += 1
        truth = self.inner.ground_truth()
        self._latest = Measurement(
            seq=self._seq,
            t=float(sample.t) - self._t_origin,
            x=np.asarray(sample.x, dtype=float).copy(),
            t_recv=time.monotonic(),
            truth=None if truth is None else np.asarray(truth, dtype=float).copy(),
        )
        self._new.notify_all()
        if self.on_publish is not None:  # e.g. forward it to another process (core.hardware.plant_process)
            self.on_publish(self._latest, self.slip_s)

    def _advance(self, target: float) -> None:
        """Step the plant to plant time ``target``, applying each pending command at its time."""
        plant, dt = self.inner, self.dt
        while True:
            with self._lock:
                due = [c for c in self._pending if c[0] <= target]
                nxt = min(due, key=lambda c: c[0]) if due else None
                if nxt is not None:
                    self._pending.remove(nxt)
            end = target if nxt is None else nxt[0]
            n = math.floor((end - plant.t) / dt + 1e-9)
            if n >= 1:
                plant.step(self._u, n * dt)
            if nxt is None:
                return
            self._u = nxt[1]

    def _loop(self) -> None:
        period = self.sensor_dt
        nxt = time.monotonic()
        try:
            while not self._stop.is_set():
                nxt += period
                now = time.monotonic()
                if nxt > now:
                    time.sleep(nxt - now)
                elif now - nxt > 0.05:
                    nxt = now  # far behind (a busy machine): resynchronise instead of bursting
                now = time.monotonic()
                target = now - self._t0 - self.slip_s + self._t_origin
                behind = target - self.inner.t
                if behind > max(4 * period, 2 * self.dt):  # slower than real time: the clock slips
                    with self._lock:
                        self.slip_s += behind - period
                    target = now - self._t0 - self.slip_s + self._t_origin
                self._advance(target)
                samples = self.inner.drain_samples()
                with self._lock:
                    self._publish(samples[-1] if samples else self.inner.measure())
        except BaseException as exc:  # surfaced to the loop by latest()
            self.error = exc
            with self._lock:
                self._new.notify_all()


__all__ = ["Measurement", "RealtimePlant", "Sent", "WallClockPlant", "is_realtime"]
