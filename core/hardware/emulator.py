"""The robot emulator: any plant served over the UDP protocol or ROS 2, like the paper's robot (400 Hz states).

Every hardware-path test runs against it over loopback; a lab can also use it to try its network before the
robot is connected. It runs the plant in real time (robot time = wall time since start), publishes a state per
tick of ``1/rate_hz`` s with the tick period jittered (uniform ± ``jitter_s``) — the rig's own irregular sensor
samples where the plant is the rig — and can drop (``loss``) and delay (``state_latency_s``,
``command_latency_s``) messages, seeded.

Like a real robot's embedded controller it validates every command (8–400 kPa, finite; others are rejected and
counted), latches an e-stop command (only the safe pressure until restarted), and vents to the safe pressure
when no command or heartbeat has arrived for ``command_timeout_s`` (its own watchdog).

Bookkeeping for tests and measurements: the wall time each state was published, the latency from a state's
publication to the arrival of the command that answers it, and optionally a JSONL log (``log_path``) of states
sent and commands received, flushed per line so that it survives the emulator being killed.
"""

from __future__ import annotations

import contextlib
import heapq
import json
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from core.hardware.links import make_robot_link
from core.hardware.protocol import CommandMsg, StateMsg
from core.hardware.transport import RobotLink, TransportConfig, UdpConfig
from core.plants.base import Plant, Sample
from core.state import P_MIN, clamp_pressure


class EmulatorConfig(BaseModel):
    """How the emulated robot behaves on the wire (units: Hz, s, probability)."""

    model_config = ConfigDict(extra="forbid")

    name: str = "emulator"
    transport: TransportConfig = Field(default_factory=lambda: UdpConfig(host="127.0.0.1", port=0))
    rate_hz: float = Field(400.0, gt=0, le=5000)
    jitter_s: float = Field(0.0005, ge=0, description="Uniform ± jitter of the tick period (s)")
    loss: float = Field(0.0, ge=0, lt=1, description="Probability that a state or a command is dropped")
    state_latency_s: float = Field(0.0, ge=0, le=1, description="Extra delay of every state (s)")
    command_latency_s: float = Field(0.0, ge=0, le=1, description="Extra delay of every command (s)")
    command_timeout_s: float = Field(
        0.5, gt=0, description="Robot-side watchdog: vent after this silence (s)"
    )
    safe_pressure_kpa: tuple[float, float, float, float] = (P_MIN, P_MIN, P_MIN, P_MIN)
    send_velocities: bool = Field(True, description="False: angles only (the lab side differentiates)")
    seed: int = 0
    log_path: str | None = Field(None, description="JSONL log of states sent and commands received")


class RobotEmulator:
    """Serves ``plant`` over the transport in ``config``; :meth:`start` runs it on a thread, :meth:`run` here."""

    def __init__(self, plant: Plant, config: EmulatorConfig | None = None) -> None:
        self.plant = plant
        self.config = config or EmulatorConfig()
        self.rng = np.random.default_rng(self.config.seed)
        self.link: RobotLink = make_robot_link(self.config.transport, self.config.name, self.config.rate_hz)
        self.safe = clamp_pressure(np.asarray(self.config.safe_pressure_kpa, dtype=float))
        self.u = self.safe.copy()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pending: list[tuple[float, int, CommandMsg, float]] = []  # heap of (due, n, cmd, t_recv)
        self._n_pending = 0
        self._delayed_states: deque[tuple[float, StateMsg]] = deque()
        self._seq = 0
        self._pub_wall: dict[int, float] = {}  # state seq (UDP) or stamp ns (ROS 2) → monotonic publish time
        self.t0 = 0.0
        self.estopped_at: float | None = None
        self.estop_reason = ""
        self.vented_at: float | None = None
        self.received: list[dict[str, Any]] = []  # every command received: t_recv, seq, p_ref, latency, estop
        self.counts = {"states": 0, "states_dropped": 0, "commands": 0, "commands_dropped": 0, "ignored": 0}
        self.ticks = 0
        #: robot time lost because the plant computed slower than real time (s)
        self.slip_s = 0.0
        self._log: TextIO | None = None
        self._last_pub_t = -1.0

    # ------------------------------------------------------------------------------------ lifecycle

    def open(self) -> dict[str, Any]:
        """Reset the plant, bind the transport; returns where a controller reaches this robot."""
        self.plant.reset(None, seed=self.config.seed)
        self.plant.drain_samples()
        if self.config.log_path:
            self._log = Path(self.config.log_path).open("a", buffering=1)  # noqa: SIM115 - closed in stop()
        self.link.start(self._on_command)
        self.t0 = time.monotonic()
        if hasattr(self.link, "epoch"):
            self.link.epoch = time.time()  # ROS 2 stamps are wall time
        address = {**self.link.address(), "epoch": getattr(self.link, "epoch", 0.0)}
        self._write_log({"kind": "open", **address})
        return address

    def start(self) -> dict[str, Any]:
        address = self.open()
        self._thread = threading.Thread(target=self._loop, name="robot-emulator", daemon=True)
        self._thread.start()
        return address

    def run(self, duration_s: float | None = None) -> None:
        """Serve on the calling thread until :meth:`stop` (or ``duration_s``)."""
        if duration_s is not None:
            timer = threading.Timer(duration_s, self._stop.set)
            timer.daemon = True
            timer.start()
        self._loop()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
            self._thread = None
        self.link.close()
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> RobotEmulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------------------------ commands

    def _write_log(self, rec: dict[str, Any]) -> None:
        if self._log is not None:
            with contextlib.suppress(ValueError, OSError):
                self._log.write(json.dumps(rec) + "\n")

    def _on_command(self, cmd: CommandMsg, t_recv: float) -> None:
        with self._lock:
            self.counts["commands"] += 1
            if not cmd.estop and self.config.loss > 0 and self.rng.random() < self.config.loss:
                self.counts["commands_dropped"] += 1
                return
            key = cmd.state_seq
            state_ns = getattr(self.link, "last_state_ns", -1)
            if state_ns >= 0:
                key = state_ns
            pub = self._pub_wall.get(key)
            latency = None if pub is None else t_recv - pub
            rec = {
                "kind": "command",
                "t_recv": t_recv - self.t0,
                "seq": cmd.seq,
                "p_ref": list(cmd.p_ref),
                "state_seq": cmd.state_seq,
                "latency_s": latency,
                "estop": cmd.estop,
            }
            self.received.append(rec)
            if cmd.estop:  # an e-stop acts now, whatever latency is configured
                self._latch_estop(cmd, t_recv)
            else:
                self._n_pending += 1
                heapq.heappush(
                    self._pending, (t_recv + self.config.command_latency_s, self._n_pending, cmd, t_recv)
                )
        self._write_log(rec)

    def _latch_estop(self, cmd: CommandMsg, t_recv: float) -> None:
        if self.estopped_at is None:
            self.estopped_at = t_recv
            self.estop_reason = cmd.reason
        self.u = clamp_pressure(np.asarray(cmd.p_ref, dtype=float))

    def _apply_due(self, now: float) -> None:
        with self._lock:
            while self._pending and self._pending[0][0] <= now:
                _, _, cmd, _ = heapq.heappop(self._pending)
                if self.estopped_at is not None:
                    self.counts["ignored"] += 1
                    continue
                self.u = clamp_pressure(np.asarray(cmd.p_ref, dtype=float))
                self.vented_at = None
            heard = getattr(self.link, "last_heard", None)
            if (
                heard is not None
                and now - heard > self.config.command_timeout_s
                and self.vented_at is None
                and self.estopped_at is None
            ):
                self.u = self.safe.copy()
                self.vented_at = now

    # ------------------------------------------------------------------------------------ states

    def _state_msg(self, s: Sample, t_stamp: float) -> StateMsg:
        x = s.x
        self._seq += 1
        return StateMsg(
            seq=self._seq,
            t=t_stamp,
            p=(float(x[0]), float(x[1]), float(x[2]), float(x[3])),
            q=(float(x[6]), float(x[7])),
            dq=(float(x[4]), float(x[5])) if self.config.send_velocities else None,
            p_applied=(float(s.u[0]), float(s.u[1]), float(s.u[2]), float(s.u[3])),
        )

    def _publish(self, msg: StateMsg, now: float) -> None:
        t_pub = time.monotonic()  # as it leaves: the command answering it can only arrive later
        delivered = self.link.publish(msg)
        key = msg.seq
        epoch = getattr(self.link, "epoch", None)
        if epoch is not None:
            key = round((epoch + msg.t) * 1e9)
        with self._lock:
            self._pub_wall[key] = t_pub
            self._pub_wall.pop(self._oldest_key(key), None)
            self.counts["states"] += 1
        self._write_log(
            {"kind": "state", "seq": msg.seq, "t": msg.t, "t_pub": t_pub - self.t0, "delivered": delivered}
        )

    def _oldest_key(self, key: int) -> int:
        # keep ~4000 entries: enough to match any command answering a state of the last 10 s
        if len(self._pub_wall) > 4000:
            return next(iter(self._pub_wall))
        return -(10**30)

    def _emit(self, msg: StateMsg, now: float) -> None:
        if self.config.loss > 0 and self.rng.random() < self.config.loss:
            with self._lock:
                self.counts["states_dropped"] += 1
            return
        if self.config.state_latency_s > 0:
            self._delayed_states.append((now + self.config.state_latency_s, msg))
        else:
            self._publish(msg, now)

    def _tick(self, now: float) -> None:
        self._apply_due(now)
        plant = self.plant
        target = now - self.t0 - self.slip_s
        period = 1.0 / self.config.rate_hz
        behind = target - plant.t
        if behind > max(4 * period, 2 * plant.dt):  # the plant is slower than real time: the clock slips
            self.slip_s += behind - period
            target = now - self.t0 - self.slip_s
        n = int(np.floor((target - plant.t) / plant.dt + 1e-9))
        if n >= 1:
            plant.step(self.u, n * plant.dt)
        samples = plant.drain_samples()
        if plant.kind == "rig":  # the rig models the sensors: its own irregular samples
            for s in samples:
                if s.t > self._last_pub_t:
                    self._last_pub_t = s.t
                    self._emit(self._state_msg(s, s.t), now)
        else:
            s = plant.measure()
            stamp = s.t if plant.dt <= period else target
            if stamp > self._last_pub_t:
                self._last_pub_t = stamp
                self._emit(self._state_msg(s, stamp), now)
        while self._delayed_states and self._delayed_states[0][0] <= now:
            self._publish(self._delayed_states.popleft()[1], now)
        self.ticks += 1

    def _loop(self) -> None:
        period = 1.0 / self.config.rate_hz
        nxt = time.monotonic()
        while not self._stop.is_set():
            jitter = (
                self.rng.uniform(-self.config.jitter_s, self.config.jitter_s) if self.config.jitter_s else 0.0
            )
            nxt += max(period + jitter, 1e-4)
            now = time.monotonic()
            if nxt - now > 0:
                time.sleep(nxt - now)
            elif now - nxt > 0.05:
                nxt = now  # far behind (a busy machine): resynchronise instead of bursting
            self._tick(time.monotonic())

    # ------------------------------------------------------------------------------------ statistics

    def _realtime_factor(self) -> float:
        wall = time.monotonic() - self.t0
        return float((wall - self.slip_s) / wall) if wall > 0 else 1.0

    def latencies(self) -> np.ndarray:
        """Latency (s) from a state's publication to the arrival of each command that named it."""
        with self._lock:
            return np.asarray(
                [r["latency_s"] for r in self.received if r["latency_s"] is not None], dtype=float
            )

    def stats(self) -> dict[str, Any]:
        lat = self.latencies()
        out: dict[str, Any] = {
            **self.counts,
            "ticks": self.ticks,
            "slip_s": self.slip_s,
            "realtime_factor": self._realtime_factor(),
            "link": self.link.stats(),
            "estopped_at": None if self.estopped_at is None else self.estopped_at - self.t0,
            "vented_at": None if self.vented_at is None else self.vented_at - self.t0,
        }
        if len(lat):
            out["latency_s"] = {
                "n": len(lat),
                "median": float(np.median(lat)),
                "p99": float(np.percentile(lat, 99)),
                "max": float(np.max(lat)),
            }
        return out
