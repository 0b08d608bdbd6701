"""The real-time loop against a robot side written from docs/udp-protocol.md alone (a raw UDP socket here, not the
project's emulator or transport): the robot logs what arrived when, and the test compares with the lab's figures.

What is pinned: every command names the state it was computed from (the robot can tell: each state's angle
encodes its seq, the test controller puts the seq it saw into the pressure it commands); latency and plan age agree
with the robot's log (same host, same monotonic clock: causality, not a timing threshold); a controller slower than
the period still gets a command out on (almost) every tick asynchronously; heartbeats keep coming while a step
computes; non-finite numbers in non-state messages and messages of another version are rejected and counted and
the run goes on; nothing ordinary reaches the robot after an e-stop.
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from core.experiments.references import StepReference
from core.experiments.runner import run_closed_loop
from core.hardware.safety import SafetyStop
from core.hardware.transport import UdpConfig
from tests.hardware.conftest import hardware, wait_for

REF = StepReference([[0.2, 0.0]], hold_s=10.0)
SAFE = [8.0, 8.0, 8.0, 8.0]


class RawRobot:
    """The robot side of protocol v1 as the spec describes it, with a log of everything sent and received.

    States at 400 Hz; the angle u of state ``seq`` is ``seq · 1e-4`` rad, so a controller's view identifies it.
    Commands are checked like the spec's robot (8–400 kPa, seq increasing unless e-stop, e-stop latched)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.0005)
        self.port = self.sock.getsockname()[1]
        self.controller: tuple[str, int] | None = None
        self.published: dict[int, float] = {}  # state seq → monotonic send time
        self.commands: list[dict[str, Any]] = []  # every command, as received, with t_recv
        self.heartbeats: list[tuple[float, dict[str, Any]]] = []
        self.hellos = 0
        self.estop = False
        self.last_cmd_seq = 0
        self.applied = SAFE
        self.inject: list[bytes] = []  # raw datagrams to send to the controller at the next tick
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _handle(self, data: bytes, addr: tuple[str, int]) -> None:
        t = time.monotonic()
        try:
            msg = json.loads(data, parse_constant=lambda c: 1 / 0)
        except Exception:
            return
        if not isinstance(msg, dict) or msg.get("v") != 1:
            return
        kind = msg.get("type")
        if kind == "hello" and msg.get("role") == "controller":
            self.controller, self.last_cmd_seq = addr, 0
            self.hellos += 1
            reply = {"v": 1, "type": "hello", "role": "robot", "name": "raw", "rate_hz": 400}
            self.sock.sendto(json.dumps(reply).encode(), addr)
        elif kind == "command":
            self.commands.append({**msg, "t_recv": t})
            p = msg.get("p_ref")
            if not (isinstance(p, list) and len(p) == 4 and all(8 <= x <= 400 for x in p)):
                return
            if msg.get("estop") is True:
                self.estop, self.applied = True, p
            elif not self.estop and msg.get("seq", -1) > self.last_cmd_seq:
                self.last_cmd_seq, self.applied = msg["seq"], p
        elif kind == "heartbeat":
            self.heartbeats.append((t, msg))

    def _run(self) -> None:
        seq, t0, nxt = 0, time.monotonic(), time.monotonic()
        while not self._stop.is_set():
            while True:
                try:
                    data, addr = self.sock.recvfrom(2048)
                except (TimeoutError, BlockingIOError):
                    break
                except OSError:
                    return
                self._handle(data, addr)
            now = time.monotonic()
            if now < nxt:
                continue
            nxt = max(nxt + 0.0025, now - 0.01)
            if self.controller is None:
                continue
            while self.inject:
                self.sock.sendto(self.inject.pop(0), self.controller)
            seq += 1
            state = {
                "v": 1,
                "type": "state",
                "seq": seq,
                "t": now - t0,
                "p": self.applied,
                "q": [seq * 1e-4, 0.0],
                "dq": [0.0, 0.0],
            }
            self.published[seq] = time.monotonic()  # stamped before it leaves: arrival can only be later
            self.sock.sendto(json.dumps(state, separators=(",", ":")).encode(), self.controller)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


class SeqController:
    """Commands p1 = 8 + (seq of the state it saw mod 390) kPa after computing ``sleep_s`` (held over its plan)."""

    def __init__(self, sleep_s: float) -> None:
        self.sleep_s = sleep_s
        self.seen: list[int] = []

    def reset(self, x0: np.ndarray | None = None) -> None:
        self.seen = []

    def step(self, x_meas: np.ndarray, x_goal: np.ndarray) -> np.ndarray:
        seq = round(x_meas[6] / 1e-4)
        self.seen.append(seq)
        time.sleep(self.sleep_s)
        return np.array([8.0 + seq % 390, 8.0, 8.0, 8.0])


@pytest.fixture
def robot() -> Any:
    r = RawRobot()
    yield r
    r.close()


def _plant(robot: RawRobot, registry: Path, **kw: Any) -> Any:
    transport = UdpConfig(host="127.0.0.1", port=robot.port, local_host="127.0.0.1")
    return hardware(transport, registry, watchdog_s=1.0, **kw)


def _ordinary(robot: RawRobot) -> list[dict[str, Any]]:
    return [c for c in robot.commands if not c.get("estop")]


@pytest.mark.parametrize("planning", ["sync", "async"])
def test_a_slow_controller_keeps_the_rate_and_every_figure_agrees_with_the_robots_log(
    planning: str, robot: RawRobot, registry: Path
) -> None:
    period, compute, duration = 0.02, 0.045, 1.5  # 2.25 periods per controller step
    plant = _plant(robot, registry)
    ctrl = SeqController(compute)
    try:
        res = run_closed_loop(
            plant,
            ctrl,
            REF,
            duration_s=duration,
            control_dt=period,
            mode="realtime",
            planning=planning,  # type: ignore[arg-type]
            max_plan_age_s=0.5,
        )
    finally:
        plant.close()
    assert "safety_stop" not in res.meta
    n = len(res.t)
    m = res.metrics
    assert n + m["ticks_skipped"] == m["control_ticks"]
    if planning == "sync":  # one step per tick at most, each at least 45 ms: at most 1.5 / 0.045 + 1 steps
        assert n <= duration / compute + 1 and res.deadline_miss.all()
    else:  # the actuation loop keeps the 50 Hz rate from its first plan on (the robot's clock starts at reset)
        assert n >= 0.75 * (duration - res.t[0]) / period
        assert n > 1.5 * (duration / compute + 1)
    assert res.state_seq is not None and res.latency_s is not None and res.plan_age_s is not None
    # the robot side: each of the run's commands arrived, in order, naming the state the lab logged for its row
    sent = [c for c in _ordinary(robot) if c["t_recv"] >= robot.published[int(res.state_seq[0])]]
    by_seq = {c["seq"]: c for c in sent}
    rows = set(res.state_seq.tolist())
    # (close() vents: the safe command, naming the last state answered, is not one of the controller's)
    ours = [c for c in sent if c["state_seq"] in rows and (c["p_ref"] != SAFE or c["state_seq"] % 390 == 0)]
    assert len(ours) >= n  # (+ keepalive re-sends of a held command, which name the same state)
    first = {}
    for c in ours:
        first.setdefault(c["state_seq"], c)
    assert len(by_seq) == len(sent)
    for i in range(n):
        seq = int(res.state_seq[i])
        # the command was computed from the state it names: the controller put that seq into p1
        c = first[seq]
        assert c["p_ref"][0] == pytest.approx(8.0 + seq % 390)
        assert c["p_ref"][0] == pytest.approx(res.u[i, 0])
    assert {8 + s % 390 for s in ctrl.seen} >= {c["p_ref"][0] for c in ours}
    # latency: the lab's (state arrival → send) sits inside the robot's (state sent → command arrived), and the
    # two differ by the loopback's two hops only; it includes the compute
    robot_lat = np.array([first[int(s)]["t_recv"] - robot.published[int(s)] for s in res.state_seq])
    first_rows = np.unique(res.state_seq, return_index=True)[1]
    lab_lat = res.latency_s[first_rows]
    rob = robot_lat[first_rows]
    assert np.all(rob >= lab_lat - 1e-6)
    assert np.median(rob - lab_lat) < 0.01
    assert np.all(res.latency_s >= compute)
    assert m["latency_median_ms"] >= compute * 1e3 and m["hw_latency_median_ms"] >= compute * 1e3
    # and the lab's own link statistics count one deadline per tick, not per call
    assert m["hw_deadline_misses"] == m["deadline_misses"] <= n


def test_heartbeats_keep_the_documented_rate_while_a_step_computes(robot: RawRobot, registry: Path) -> None:
    plant = _plant(robot, registry, hold_limit_s=3.0)
    try:
        res = run_closed_loop(
            plant, SeqController(0.7), REF, duration_s=1.4, control_dt=0.02, mode="realtime", planning="sync"
        )
    finally:
        plant.close()
    assert "safety_stop" not in res.meta and 1 <= len(res.t) <= 3
    beats = robot.heartbeats
    for _, hb in beats:  # the documented shape: v, type, integer seq, number t
        assert set(hb) == {"v", "type", "seq", "t"} and isinstance(hb["seq"], int) and math.isfinite(hb["t"])
    assert [hb["seq"] for _, hb in beats] == sorted({hb["seq"] for _, hb in beats})
    t = np.array([b[0] for b in beats])
    # every 0.2 s from the plant's own thread, also during the 0.7 s steps: ≥ 3 inside each of them
    span = t[-1] - t[0]
    assert len(t) >= math.floor(span / 0.2) - 1 and span >= 1.0
    assert np.all(np.diff(t) > 0.15)  # and not faster than documented


def test_non_finite_and_foreign_messages_are_rejected_counted_and_the_run_goes_on(
    robot: RawRobot, registry: Path
) -> None:
    bad = [
        b'{"v":1,"type":"heartbeat","seq":3,"t":NaN}',
        b'{"v":1,"type":"heartbeat","seq":Infinity,"t":1.0}',
        b'{"v":1,"type":"hello","role":"robot","name":"raw","rate_hz":-Infinity}',
        b'{"v":2,"type":"state","seq":99999,"t":1.0,"p":[NaN,8,8,8],"q":[0,0]}',
        b'{"v":2,"type":"heartbeat","seq":1,"t":1.0}',
        b'{"v":1,"type":"telemetry","x":NaN}',
        b'{"v":1,"type":"heartbeat","seq":4,"t":1e999}',
    ]
    plant = _plant(robot, registry)
    frames: list[int] = []

    def on_frame(f: dict[str, Any]) -> None:
        frames.append(1)
        if len(frames) == 5:
            robot.inject.extend(bad)

    try:
        res = run_closed_loop(
            plant,
            SeqController(0.0),
            REF,
            duration_s=1.0,
            control_dt=0.02,
            mode="realtime",
            planning="async",
            on_frame=on_frame,
        )
        rejected = plant.stats()["link"]["rejected"]
        assert "safety_stop" not in res.meta  # the run went on to its end
        assert res.t[-1] > 0.9
        assert rejected.get("non_finite") == 4 and rejected.get("version") == 2
        assert rejected.get("unknown_type") == 1
        assert res.metrics["hw_rejected"] == 7
        # only a bad *state* stops a run: the same NaN in a v1 state does
        plant.reset()
        robot.inject.append(b'{"v":1,"type":"state","seq":999999,"t":99.0,"p":[NaN,8,8,8],"q":[0,0]}')
        with pytest.raises(SafetyStop) as info:
            for _ in range(100):
                plant.step(np.array(SAFE), 0.02)
        assert info.value.event.kind == "invalid_state"
    finally:
        plant.close()


def test_nothing_ordinary_reaches_the_robot_after_an_estop(robot: RawRobot, registry: Path) -> None:
    plant = _plant(robot, registry)
    box: list[Any] = []

    def run() -> None:
        box.append(
            run_closed_loop(
                plant,
                SeqController(0.005),
                REF,
                duration_s=5.0,
                control_dt=0.01,
                mode="realtime",
                planning="async",
                max_plan_age_s=1.0,
            )
        )

    th = threading.Thread(target=run)
    try:
        th.start()
        assert wait_for(lambda: len(robot.commands) > 20)
        plant.estop("test e-stop")
        th.join(10.0)
        assert not th.is_alive()
        time.sleep(0.15)  # the plant's keepalive would re-send in this time (every 50 ms)
    finally:
        plant.close()
    res = box[0]
    assert res.meta["safety_stop"]["kind"] == "estop"
    time.sleep(0.05)
    cmds = robot.commands
    first = next(i for i, c in enumerate(cmds) if c.get("estop"))
    after = cmds[first:]
    assert len(after) >= 3  # the two vents, then the re-sends and close()'s
    assert all(c.get("estop") is True and c["p_ref"] == SAFE for c in after)
    assert robot.estop and robot.applied == SAFE


class GenController:
    """Commands p1 = 8 + (its generation mod 390) kPa after computing ``sleep_s``: a command names its generation."""

    def __init__(self, sleep_s: float) -> None:
        self.sleep_s, self.gen = sleep_s, 0

    def reset(self, x0: np.ndarray | None = None) -> None:
        self.gen = 0

    def step(self, x_meas: np.ndarray, x_goal: np.ndarray) -> np.ndarray:
        self.gen += 1
        time.sleep(self.sleep_s)
        return np.array([8.0 + self.gen % 390, 8.0, 8.0, 8.0])


@pytest.mark.parametrize("kind", ["udp", "ros2"])
def test_async_against_the_emulator_agrees_with_its_log(kind: str, emulator, registry: Path) -> None:
    """The same over the project's transports (ROS 2 names the state by its stamp, not a seq)."""
    em, transport = emulator(kind, f"rt_{kind}")
    plant = hardware(transport, registry, watchdog_s=1.0)
    try:
        res = run_closed_loop(
            plant,
            GenController(0.045),
            REF,
            duration_s=1.2,
            control_dt=0.02,
            mode="realtime",
            planning="async",
            max_plan_age_s=0.5,
        )
    finally:
        plant.close()
    assert "safety_stop" not in res.meta
    n = len(res.t)
    assert n >= 0.75 * (1.2 - res.t[0]) / 0.02
    assert res.latency_s is not None and res.state_seq is not None
    gens = np.round(res.u[:, 0] - 8.0).astype(int)
    first_row = {g: i for i, g in reversed(list(enumerate(gens)))}
    got: dict[int, dict[str, Any]] = {}
    for r in em.received:
        g = round(r["p_ref"][0] - 8.0)
        if g in first_row and g not in got and not r["estop"]:
            got[g] = r
    if kind == "udp":
        assert set(got) == set(first_row)  # every plan's first command arrived
    else:  # ROS 2's commands are keep-last-1: a newer command may replace one not yet delivered
        assert set(got) <= set(first_row) and len(got) >= 0.8 * len(first_row)
    for g, r in got.items():
        i = first_row[g]
        if kind == "udp":
            assert r["state_seq"] == res.state_seq[i]  # it names the state its plan was computed from
        # the emulator's latency (state published → command arrived) contains the lab's (arrival → send)
        assert r["latency_s"] is not None and r["latency_s"] >= res.latency_s[i] - 1e-6
        assert res.latency_s[i] >= 0.045
