"""``HardwarePlant``: a real robot (or the robot emulator) behind the :class:`core.plants.base.Plant` interface.

Data collection, training and experiments run against it unchanged. Time is the robot's: sample timestamps are
the robot's own, shifted so that the first sample after :meth:`HardwarePlant.reset` is at t ≈ 0; wall-clock
waiting happens inside :meth:`HardwarePlant.step` (a robot cannot run faster than real time).

Threads: the transport's receive thread stores every state (and checks it); a supervisor thread (2 ms tick) runs
the watchdog, the deadline / stall checks and the keepalive that re-sends the held command; the e-stop listener
waits on its loopback control socket (see :mod:`core.hardware.estop`). Any stop vents to the safe pressure at
once from the thread that detects it; the controller's next :meth:`~HardwarePlant.step` raises
:class:`~core.hardware.safety.SafetyStop`. Samples already received are never discarded by a stop.
"""

from __future__ import annotations

import contextlib
import json
import socket
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from core.hardware import estop
from core.hardware.links import make_controller_link
from core.hardware.protocol import CommandMsg, ProtocolError, StateMsg
from core.hardware.realtime import Measurement, Sent
from core.hardware.safety import STOP_KINDS, SafetyConfig, SafetyEvent, SafetyLayer, SafetyStop
from core.hardware.transport import (
    ControllerLink,
    Ros2Config,
    TransportConfig,
    UdpConfig,
)
from core.plants.base import Plant, Sample
from core.state import clamp_pressure

#: Most samples kept for drain_samples() / statistics (1.44 M = an hour at 400 Hz); older ones are dropped.
MAX_BUFFERED = 1_440_000


class HardwareError(RuntimeError):
    """The robot could not be reached (no state within ``connect_timeout_s``)."""


class HardwareConfig(BaseModel):
    """Configuration of a hardware plant (recorded with every dataset and experiment)."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field("robot", description="Name recorded with results")
    transport: TransportConfig = Field(default_factory=UdpConfig)
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    rate_hz: float = Field(400.0, gt=0, description="The robot's nominal state rate (for loss statistics)")
    connect_timeout_s: float = Field(5.0, gt=0, description="reset() fails if no state arrives in this time")
    settle_s: float = Field(0.0, ge=0, description="reset() holds the initial pressures this long")
    keepalive_s: float = Field(0.05, gt=0, description="Re-send the held command at least this often (s)")
    velocity_filter: float = Field(
        0.5,
        gt=0,
        le=1,
        description="When the robot sends no velocities: low-pass weight of the new difference",
    )
    estop_listener: bool = Field(True, description="Listen on a loopback control socket for the e-stop")
    registry_dir: str | None = Field(None, description="E-stop registry (default: core.hardware.estop)")
    event_log: str | None = Field(None, description="Append safety events to this JSONL file")


class HardwarePlant(Plant):
    """The robot at the far end of a transport, with the safety layer always on."""

    kind = "hardware"

    def __init__(self, config: HardwareConfig | dict[str, Any] | None = None) -> None:
        if config is None:
            config = HardwareConfig()
        elif isinstance(config, dict):
            config = HardwareConfig.model_validate(config)
        self.config = config
        self.dt = 1.0 / config.rate_hz
        self.safety = SafetyLayer(config.safety)
        self.link: ControllerLink | None = None
        self.events: list[SafetyEvent] = []
        self._lock = threading.RLock()
        self._new_state = threading.Condition(self._lock)
        self._stopped = threading.Event()
        self._closing = threading.Event()
        self._stop_event: SafetyEvent | None = None
        self._estop_latched = False
        # state
        self._latest: StateMsg | None = None
        self._latest_x: np.ndarray | None = None
        self._latest_recv = 0.0
        self._last_sample: Sample | None = None
        self._t_origin: float | None = None
        self._samples: list[Sample] = []
        self._samples_dropped = 0
        # (seq, robot t, t_recv monotonic) for statistics; bounded (an hour at 400 Hz)
        self._raw: deque[tuple[int, float, float]] = deque(maxlen=MAX_BUFFERED)
        self._recv_times: dict[int, float] = {}
        self._n_states = 0
        self._dq_est = np.zeros(2)
        self._prev_q: tuple[float, np.ndarray] | None = None
        # commands
        self._u = self.safety.safe_command
        self._cmd_seq = 0
        self._answer_seq = -1
        self._last_send = 0.0
        self._last_cmd = 0.0
        self._hold_until: float | None = None
        self._miss_flagged = False
        self._count_overruns = True  # step() schedules holds; actuate() callers count their own ticks
        self._running = False
        self.command_log: list[tuple[float, float, np.ndarray]] = []  # (t_send monotonic, robot t, u sent)
        self._latencies: deque[float] = deque(maxlen=100_000)
        self._deadline_misses = 0
        self._max_overrun = 0.0
        self._hb_seq = 0
        self._last_hb = 0.0
        #: monotonic send time of every heartbeat (UDP), for tests and records
        self.heartbeats_sent: deque[float] = deque(maxlen=100_000)
        #: the last command handed to the transport (for records and tests)
        self.last_sent: CommandMsg | None = None
        # threads
        self._supervisor: threading.Thread | None = None
        self._control_sock: socket.socket | None = None
        self._control_thread: threading.Thread | None = None
        self._control_token = estop.new_token()
        self._registry_file: Path | None = None

    # ------------------------------------------------------------------------------------ connection

    def connect(self) -> None:
        """Open the transport, the supervisor and the e-stop listener (idempotent)."""
        if self.link is not None:
            return
        self._closing.clear()
        self.link = make_controller_link(self.config.transport, name=self.config.name)
        self.link.start(self._on_state, self._on_reject)
        self._supervisor = threading.Thread(target=self._supervise, name="hardware-supervisor", daemon=True)
        self._supervisor.start()
        if self.config.estop_listener:
            self._start_estop_listener()

    def _robot_target(self) -> dict[str, Any]:
        t = self.config.transport
        if isinstance(t, UdpConfig):
            return {"kind": "udp", "host": t.host, "port": t.port}
        assert isinstance(t, Ros2Config)
        return t.model_dump()

    def _start_estop_listener(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.1)
        self._control_sock = sock
        self._control_thread = threading.Thread(target=self._estop_loop, name="hardware-estop", daemon=True)
        self._control_thread.start()
        registry = (
            Path(self.config.registry_dir) if self.config.registry_dir else estop.default_registry_dir()
        )
        try:
            self._registry_file = estop.register(
                registry,
                {
                    "name": self.config.name,
                    "control_port": sock.getsockname()[1],
                    "token": self._control_token,
                    "robot": self._robot_target(),
                    "safe_pressure_kpa": list(self.config.safety.safe_pressure_kpa),
                },
            )
        except OSError as exc:
            self._record("link_error", f"could not write the e-stop registry: {exc}", stop=False)

    @property
    def control_port(self) -> int:
        """The loopback port of the e-stop listener (0 when it is off)."""
        return self._control_sock.getsockname()[1] if self._control_sock is not None else 0

    def _estop_loop(self) -> None:
        sock = self._control_sock
        assert sock is not None
        while not self._closing.is_set():
            try:
                data, addr = sock.recvfrom(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                msg = json.loads(data)
                ok = (
                    isinstance(msg, dict)
                    and msg.get("type") == estop.ESTOP_TYPE
                    and msg.get("token") == self._control_token
                )
            except (json.JSONDecodeError, UnicodeDecodeError):
                ok = False
            if not ok:
                continue
            self.estop(str(msg.get("reason", "e-stop"))[:200])
            with contextlib.suppress(OSError):
                sock.sendto(json.dumps({"type": "estop_ack", "t": time.time()}).encode(), addr)

    # ------------------------------------------------------------------------------------ receiving

    def _on_reject(self, exc: ProtocolError) -> None:
        # only a bad *state* (a broken sensor) stops the run; any other rejected message is counted and dropped
        if exc.bad_state:
            self._stop("invalid_state", f"state rejected: {exc}")

    def _on_state(self, msg: StateMsg, t_recv: float) -> None:
        q = np.asarray(msg.q, dtype=float)
        if msg.dq is not None:
            dq = np.asarray(msg.dq, dtype=float)
        else:  # the paper's robot: velocities differentiated from the angles, lightly filtered
            if self._prev_q is not None and msg.t > self._prev_q[0]:
                raw = (q - self._prev_q[1]) / (msg.t - self._prev_q[0])
                a = self.config.velocity_filter
                self._dq_est = a * raw + (1 - a) * self._dq_est
            self._prev_q = (msg.t, q)
            dq = self._dq_est.copy()
        x = np.concatenate([np.asarray(msg.p, dtype=float), dq, q])
        problem = self.safety.check_state(x)
        with self._lock:
            if self._t_origin is None:
                self._t_origin = msg.t
            t = msg.t - self._t_origin
            u = np.asarray(msg.p_applied, dtype=float) if msg.p_applied is not None else self._u.copy()
            sample = Sample(t=t, x=x, u=u)
            self._latest, self._latest_x, self._latest_recv = msg, x, t_recv
            self._last_sample = sample
            if len(self._samples) >= MAX_BUFFERED:  # nobody drains (an experiment): keep the newest hour
                del self._samples[: MAX_BUFFERED // 10]
                self._samples_dropped += MAX_BUFFERED // 10
            self._samples.append(sample)
            self._raw.append((msg.seq, msg.t, t_recv))
            self._recv_times[msg.seq] = t_recv
            self._recv_times.pop(msg.seq - 2000, None)
            self._n_states += 1
            self._new_state.notify_all()
        if problem is not None:
            self._stop(problem[0], problem[1])

    # ------------------------------------------------------------------------------------ sending

    def _send(self, u: np.ndarray, *, estop_flag: bool = False, reason: str = "") -> None:
        # under the lock: commands leave in the order they are numbered (the robot drops older numbers)
        link = self.link
        if link is None:
            return
        with self._lock:
            if self._estop_latched and not estop_flag:
                # after an e-stop nothing ordinary leaves: re-sends (keepalive, close) repeat the e-stop itself
                u, estop_flag = self.safety.safe_command, True
                reason = reason or "e-stop latched"
            self._cmd_seq += 1
            cmd = CommandMsg(
                seq=self._cmd_seq,
                p_ref=(float(u[0]), float(u[1]), float(u[2]), float(u[3])),
                state_seq=self._answer_seq,
                estop=estop_flag,
                reason=reason,
            )
            self._last_send = time.monotonic()
            self.last_sent = cmd
            link.send(cmd)

    def _record(
        self, kind: str, reason: str, *, stop: bool, command: np.ndarray | None = None, **detail: Any
    ) -> SafetyEvent:
        t_robot = None
        if self._latest is not None and self._t_origin is not None:
            t_robot = self._latest.t - self._t_origin
        ev = SafetyEvent(
            kind=kind,
            reason=reason,
            t_robot=t_robot,
            stop=stop,
            command=None if command is None else tuple(float(v) for v in command),
            detail=detail,
        )
        self.events.append(ev)
        if self.config.event_log:
            with contextlib.suppress(OSError), Path(self.config.event_log).open("a") as f:
                f.write(json.dumps(ev.to_dict()) + "\n")
        return ev

    def _stop(self, kind: str, reason: str, **detail: Any) -> None:
        """Vent, latch and record a stop (first one wins; later causes are recorded as detail only)."""
        with self._lock:
            if self._stopped.is_set():
                return
            safe = self.safety.safe_command
            self._u = safe
            self._running = False
            self._stopped.set()
        # send before recording: the robot must not wait on a file write
        self._send(safe, estop_flag=kind == "estop", reason=reason)
        self._send(safe, estop_flag=kind == "estop", reason=reason)
        self.safety.note_sent(safe, time.monotonic())
        ev = self._record(kind, reason, stop=True, command=safe, **detail)
        with self._lock:
            self._stop_event = ev
            self._new_state.notify_all()

    def estop(self, reason: str = "e-stop") -> None:
        """Vent now and latch: the run stops and :meth:`reset` refuses until :meth:`clear_estop`."""
        with self._lock:
            self._estop_latched = True
        self._stop("estop", reason)

    def clear_estop(self) -> None:
        """Acknowledge an e-stop (an operator decision); the next :meth:`reset` may run again."""
        with self._lock:
            self._estop_latched = False

    def _supervise(self) -> None:
        while not self._closing.wait(0.002):
            now = time.monotonic()
            cfg = self.config.safety
            armed = self._t_origin is not None and not self._stopped.is_set()
            if armed and now - self._latest_recv > cfg.watchdog_s:
                silent = now - self._latest_recv
                self._stop("watchdog", f"no state from the robot for {silent * 1e3:.0f} ms", silent_s=silent)
                continue
            if armed and self._running and self._hold_until is not None:
                overrun = now - self._hold_until
                if overrun > cfg.deadline_slack_s and self._count_overruns and not self._miss_flagged:
                    self._miss_flagged = True
                    with self._lock:
                        self._deadline_misses += 1
                if (
                    overrun > cfg.hold_limit_s
                ):  # the hold it asked for ended this long ago: the controller is gone
                    self._stop(
                        "controller_stalled",
                        f"no command for {overrun * 1e3:.0f} ms after the hold ended; vented",
                        overrun_s=overrun,
                        held_s=now - self._last_cmd,
                    )
                    continue
            if self.link is not None and now - self._last_send >= self.config.keepalive_s:
                with self._lock:  # under the lock: a stop between reading _u and sending must not be undone
                    self._send(self._u)  # hold the last safe command (and keep the robot's own watchdog fed)
            transport = self.config.transport
            if (
                self.link is not None
                and isinstance(transport, UdpConfig)
                and now - self._last_hb >= transport.heartbeat_s
            ):  # at the documented rate, whatever the controller is doing (this thread never computes)
                self._hb_seq += 1
                self._last_hb = now
                self.link.heartbeat(self._hb_seq)
                self.heartbeats_sent.append(now)

    # ------------------------------------------------------------------------------------ Plant API

    def _raise_if_stopped(self) -> None:
        if self._stopped.is_set():
            ev = self._stop_event
            for _ in range(100):  # the stopping thread records the event right after venting
                if ev is not None:
                    break
                time.sleep(0.001)
                ev = self._stop_event
            raise SafetyStop(ev or SafetyEvent(kind="unknown", reason="stopped", stop=True))

    def reset(self, x0: np.ndarray | None = None, *, seed: int | None = None) -> Sample:
        """Connect (if needed), wait for the robot's first state, command ``x0``'s pressures (default: safe).

        The robot's state cannot be set: ``x0`` only gives the initial command; ``seed`` is unused (recorded).
        """
        if self._estop_latched:
            raise SafetyStop(
                self._stop_event
                or SafetyEvent(kind="estop", reason="e-stop latched; clear_estop() first", stop=True)
            )
        self.connect()
        with self._lock:
            self._stopped.clear()
            self._stop_event = None
            self._running = False
            self._hold_until = None
            self._count_overruns = True
            self._t_origin = None
            self._samples.clear()
            self._raw.clear()
            self._latest = None
            self._last_sample = None
            self._prev_q = None
            self._dq_est = np.zeros(2)
        self.safety.reset()
        u0 = self.safety.safe_command if x0 is None else clamp_pressure(np.asarray(x0, dtype=float)[:4])
        with self._lock:
            self._u = u0
        deadline = time.monotonic() + self.config.connect_timeout_s
        with self._lock:
            while self._latest is None or self._t_origin is None:
                self._send(u0)
                left = deadline - time.monotonic()
                if left <= 0:
                    raise HardwareError(
                        f"no state from the robot within {self.config.connect_timeout_s:g} s "
                        f"({self.config.transport.kind}: {self._robot_target()})"
                    )
                self._new_state.wait(min(left, 0.1))
        self.safety.note_sent(u0, time.monotonic())
        if self.config.settle_s > 0:
            self._stopped.wait(self.config.settle_s)
            self._raise_if_stopped()
        return self.measure()

    def step(self, u: np.ndarray, duration: float) -> Sample:
        """Send ``u`` (4,) kPa through the safety layer and hold it; return the latest sample.

        Holds are scheduled back to back: the hold ends ``duration`` s after the previous one ended (not after
        this call), so time the caller spends between steps (the controller's computation) is part of the hold
        and a loop calling ``step(u, dt)`` runs at 1/dt while it computes in under dt. A call arriving more than
        ``deadline_slack_s`` after the previous hold ended is a deadline miss: the robot held the last safe
        command meanwhile, and the schedule restarts from now.
        """
        self._raise_if_stopped()
        if self._latest is None:
            raise HardwareError("step() before reset()")
        now = time.monotonic()
        cfg = self.config.safety
        with self._lock:
            self._count_overruns = True
            start = now
            if self._hold_until is not None:
                overrun = now - self._hold_until
                self._max_overrun = max(self._max_overrun, overrun)
                if overrun > cfg.deadline_slack_s:
                    if not self._miss_flagged:
                        self._deadline_misses += 1
                else:
                    start = min(self._hold_until, now)
            q = None if self._latest_x is None else self._latest_x[6:8].copy()
        res = self.safety.filter_command(np.asarray(u, dtype=float), now, q)
        for axis, hit in enumerate(res.soft_limited):
            if hit:
                self._record(
                    "soft_limit", f"axis {'uv'[axis]} past the soft joint limit; command limited", stop=False
                )
        end = start + max(float(duration), 0.0)
        with self._lock:
            if not self._stopped.is_set():  # a stop may land while filtering: never send past it
                self._u = res.u
                recv = self._recv_times.get(self._answer_seq)
                if recv is not None:
                    self._latencies.append(now - recv)
                self._running = True
                self._last_cmd = now
                self._hold_until = end
                self._miss_flagged = False
                self.command_log.append((now, self._latest_t(), res.u.copy()))
                self._send(res.u)
        while True:
            left = end - time.monotonic()
            if left <= 0 or self._stopped.wait(left):
                break
        self._raise_if_stopped()
        return self.measure()

    def wait_for_time(self, t: float, timeout: float = 1.0) -> bool:
        """Wait (holding the current command) until a state with robot time ≥ ``t`` arrived; False on timeout."""
        end = time.monotonic() + timeout
        with self._lock:
            while self._latest_t() < t and not self._stopped.is_set():
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._new_state.wait(min(left, 0.05))
        self._raise_if_stopped()
        return True

    # ------------------------------------------------------------------------------------ real-time API

    def latest(self) -> Measurement:
        """The newest state (seq, robot time since reset, (8,) x, arrival on the monotonic clock); never blocks.

        Raises :class:`SafetyStop` once the run is stopped."""
        self._raise_if_stopped()
        with self._lock:
            if self._latest is None or self._latest_x is None or self._t_origin is None:
                raise HardwareError("no state yet: call reset() first")
            return Measurement(
                self._latest.seq, self._latest.t - self._t_origin, self._latest_x.copy(), self._latest_recv
            )

    def wait_newer(self, seq: int, timeout: float) -> Measurement | None:
        """The newest state once it is another than ``seq`` (stale states never get here); None on timeout."""
        end = time.monotonic() + timeout
        with self._lock:
            while self._latest is None or self._latest.seq == seq:
                if self._stopped.is_set():
                    break
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._new_state.wait(min(left, 0.05))
        return self.latest()

    def actuate(self, u: np.ndarray, *, state_seq: int, hold_s: float, deadline: float | None = None) -> Sent:
        """Send ``u`` (4,) kPa through the safety layer now, naming ``state_seq`` (the state it was computed
        from); never waits. ``hold_s``: when the next command is due (the stall check starts from then);
        ``deadline``: monotonic s by which it should have left (later: one deadline miss for this tick).

        Latency (this state's arrival → this send) is recorded per call. Raises :class:`SafetyStop` once stopped.
        """
        self._raise_if_stopped()
        if self._latest is None:
            raise HardwareError("actuate() before reset()")
        with self._lock:
            q = None if self._latest_x is None else self._latest_x[6:8].copy()
        res = self.safety.filter_command(np.asarray(u, dtype=float), time.monotonic(), q)
        for axis, hit in enumerate(res.soft_limited):
            if hit:
                self._record(
                    "soft_limit", f"axis {'uv'[axis]} past the soft joint limit; command limited", stop=False
                )
        with self._lock:
            now = time.monotonic()
            if not self._stopped.is_set():  # a stop may land while filtering: never send past it
                self._u = res.u
                self._answer_seq = int(state_seq)  # keepalive re-sends name the same state
                self._send(res.u)
                now = self._last_send
                recv = self._recv_times.get(int(state_seq))
                if recv is not None:
                    self._latencies.append(now - recv)
                if deadline is not None and now > deadline:
                    self._deadline_misses += 1
                    self._max_overrun = max(self._max_overrun, now - deadline)
                self._running = True
                self._count_overruns = False
                self._last_cmd = now
                self._hold_until = now + max(float(hold_s), 0.0)
                self.command_log.append((now, self._latest_t(), res.u.copy()))
        self._raise_if_stopped()
        return Sent(res.u.copy(), now)

    def safety_stop(self, kind: str, reason: str, **detail: Any) -> None:
        """Stop the run from the controller's side (e.g. ``plan_stale``): vent, latch, record."""
        self._stop(kind, reason, **detail)

    def _latest_t(self) -> float:
        if self._latest is None or self._t_origin is None:
            return 0.0
        return self._latest.t - self._t_origin

    def measure(self) -> Sample:
        """The latest state (the next command sent is recorded as answering it)."""
        with self._lock:
            if self._latest is None or self._last_sample is None:
                raise HardwareError("no state yet: call reset() first")
            self._answer_seq = self._latest.seq
            return self._last_sample

    def drain_samples(self) -> list[Sample]:
        """Every state received since the last call, in arrival order, with the robot's timestamps."""
        with self._lock:
            out, self._samples = self._samples, []
            return out

    @property
    def t(self) -> float:
        return self._latest_t()

    def received(self) -> np.ndarray:
        """(N, 3) every state received since :meth:`reset`: robot seq, robot timestamp (s, raw), arrival (monotonic s)."""
        with self._lock:
            return np.asarray(self._raw, dtype=float).reshape(-1, 3)

    @property
    def stopped(self) -> SafetyEvent | None:
        """The event that stopped the run, or None while it may continue."""
        return self._stop_event if self._stopped.is_set() else None

    def stats(self) -> dict[str, Any]:
        """Link counters, latency (s) from a state's arrival to the command answering it, deadlines, sample gaps."""
        with self._lock:
            lat = np.asarray(self._latencies, dtype=float)
            raw = np.asarray([r[1] for r in self._raw], dtype=float)
        gaps = np.diff(raw) if len(raw) > 1 else np.zeros(0)
        nominal = 1.0 / self.config.rate_hz
        missing = int(np.sum(np.maximum(np.round(gaps / nominal) - 1, 0))) if len(gaps) else 0
        out: dict[str, Any] = {
            "states": self._n_states,
            "samples_dropped_undrained": self._samples_dropped,
            "commands": self._cmd_seq,
            "link": self.link.stats() if self.link is not None else {},
            "deadline_misses": self._deadline_misses,
            "max_overrun_s": self._max_overrun,
            "safety": dict(self.safety.counts),
            "events": len(self.events),
            "state_interval_s": _summary(gaps),
            "states_missing_est": missing,
            "latency_s": _summary(lat),
        }
        return out

    def link_metrics(self) -> dict[str, float]:
        """Flat metrics for an experiment's record (the runner merges them): latencies and intervals in ms."""
        st = self.stats()
        lat, gaps = st["latency_s"], st["state_interval_s"]
        nan = float("nan")
        return {
            "hw_latency_median_ms": lat.get("median", nan) * 1e3,
            "hw_latency_p99_ms": lat.get("p99", nan) * 1e3,
            "hw_state_interval_median_ms": gaps.get("median", nan) * 1e3,
            "hw_state_interval_p99_ms": gaps.get("p99", nan) * 1e3,
            "hw_states": float(st["states"]),
            "hw_states_missing_est": float(st["states_missing_est"]),
            "hw_states_lost": float(st["link"].get("lost", 0)),
            "hw_rejected": float(st["link"].get("rejected_total", 0)),
            "hw_deadline_misses": float(st["deadline_misses"]),
            "hw_max_overrun_ms": st["max_overrun_s"] * 1e3,
            "hw_safety_events": float(st["events"]),
        }

    def describe(self) -> dict[str, object]:
        return {"kind": self.kind, "dt": self.dt, "config": self.config.model_dump(mode="json")}

    def close(self) -> None:
        """Vent (send the safe command), stop the threads, close the link, leave the e-stop registry."""
        if self.link is not None:
            safe = self.safety.safe_command
            self._u = safe
            self._send(safe)
        self._closing.set()
        for th in (self._supervisor, self._control_thread):
            if th is not None and th is not threading.current_thread():
                th.join(timeout=1.0)
        self._supervisor = self._control_thread = None
        if self._control_sock is not None:
            self._control_sock.close()
            self._control_sock = None
        estop.unregister(self._registry_file)
        self._registry_file = None
        if self.link is not None:
            self.link.close()
            self.link = None

    def __enter__(self) -> HardwarePlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _summary(v: np.ndarray) -> dict[str, float]:
    if len(v) == 0:
        return {"n": 0}
    return {
        "n": len(v),
        "median": float(np.median(v)),
        "p99": float(np.percentile(v, 99)),
        "max": float(np.max(v)),
        "mean": float(np.mean(v)),
    }


__all__ = ["STOP_KINDS", "HardwareConfig", "HardwareError", "HardwarePlant", "SafetyStop"]
