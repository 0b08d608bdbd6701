"""Faults on the hardware path, over loopback against the emulator: a killed robot, loss and jitter, the e-stop,
malformed and out-of-range messages."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from core.hardware.estop import active_entries, trigger_estop
from core.hardware.protocol import PROTOCOL_VERSION, StateMsg, encode
from core.hardware.safety import SafetyStop
from core.hardware.transport import Ros2Config, UdpControllerLink
from core.state import P_MIN
from tests.hardware.conftest import hardware, read_log, spawn_emulator, wait_for

SAFE = (P_MIN,) * 4
PUSH = np.array([250.0, 8.0, 120.0, 8.0])


@pytest.mark.parametrize("kind", ["udp", "ros2"])
def test_killed_robot_stops_the_run_with_a_watchdog_record_and_loses_nothing(
    kind: str, tmp_path: Path, registry: Path
) -> None:
    log = tmp_path / "emulator.jsonl"
    proc, transport, address = spawn_emulator(kind, f"kill_{kind}", log)
    plant = hardware(transport, registry, watchdog_s=0.4, connect_timeout_s=20.0)
    samples = []
    killed_at = None
    try:
        plant.reset()
        with pytest.raises(SafetyStop) as info:
            for k in range(2000):
                samples += plant.drain_samples()
                if k == 15:
                    proc.kill()
                    proc.wait()
                    killed_at = time.time()
                plant.step(PUSH, 0.02)
        samples += plant.drain_samples()
        ev = info.value.event
        assert ev.kind == "watchdog" and ev.stop
        assert killed_at is not None and ev.t_wall >= killed_at
        assert ev.detail["silent_s"] >= 0.4
        assert plant.events[-1] == ev and ev.command == SAFE
        # the last command that left for the robot was the safe one
        assert plant.last_sent is not None and plant.last_sent.p_ref == SAFE
        assert plant.stopped == ev
        with pytest.raises(SafetyStop):  # and the run stays stopped
            plant.step(PUSH, 0.02)
    finally:
        plant.close()
        if proc.poll() is None:
            proc.kill()
    # nothing recorded is lost: every state the plant took in was handed out by drain_samples, none is invented,
    # and every state the emulator logged as delivered after the first one the plant saw is among them (UDP) or,
    # where the transport may drop (ROS 2's sensor-data QoS is best effort, keep last 10: a starved reader misses
    # states), every one missed shows as a gap the plant counts (states_missing_est), never silently
    received = plant.received()
    assert len(samples) == len(received) > 0
    epoch = address.get("epoch", 0.0) if kind == "ros2" else 0.0
    got = np.round(received[:, 1] - epoch, 5)
    sent = np.round([r["t"] for r in read_log(log) if r["kind"] == "state" and r.get("delivered")], 5)
    assert len(set(got) - set(sent)) <= 1  # at most the one in flight when the log line was cut
    sent = sent[(sent >= got.min()) & (sent <= got.max())]
    missed = set(sent) - set(got)
    if kind == "udp":
        assert not missed  # loopback UDP: nothing lost in transport
    else:
        assert len(missed) <= plant.stats()["states_missing_est"] + 1, (len(missed), plant.stats())


@pytest.mark.parametrize("kind", ["udp", "ros2"])
def test_loss_and_jitter_are_survived_and_shown_in_the_statistics(
    kind: str, emulator, registry: Path
) -> None:
    em, transport = emulator(
        kind,
        f"loss_{kind}",
        loss=0.15,
        jitter_s=0.001,
        state_latency_s=0.002,
        command_latency_s=0.002,
        seed=3,
    )
    plant = hardware(transport, registry, watchdog_s=0.5)
    try:
        plant.reset()
        for _ in range(40):
            plant.step(PUSH, 0.02)
        assert plant.stopped is None
        st = plant.stats()
    finally:
        plant.close()
    es = em.stats()
    assert es["states_dropped"] > 0 and es["commands_dropped"] > 0
    nominal = 1 / 400
    assert st["state_interval_s"]["max"] > 1.5 * nominal  # the drops show as gaps
    assert st["states_missing_est"] > 0
    if kind == "udp":
        assert st["link"]["lost"] > 0  # sequence numbers make the loss exact
    # every command the emulator accepted was one the plant sent
    assert es["commands"] - es["commands_dropped"] <= st["commands"]


@pytest.mark.parametrize("kind", ["udp", "ros2"])
def test_estop_reaches_the_robot_and_only_safe_commands_follow(kind: str, emulator, registry: Path) -> None:
    em, transport = emulator(kind, f"estop_{kind}")
    plant = hardware(transport, registry, watchdog_s=0.5)
    period = 0.02
    stop_box: list[SafetyStop] = []

    def worker() -> None:  # the experiment, as a job's worker would run it
        try:
            while True:
                plant.step(PUSH, period)
        except SafetyStop as exc:
            stop_box.append(exc)

    try:
        plant.reset()
        th = threading.Thread(target=worker)
        th.start()
        assert wait_for(lambda: len(em.received) > 10)
        assert [e["name"] for e in active_entries(registry)] == ["robot"]
        t_trigger = time.monotonic()
        reports = trigger_estop(registry, "test e-stop", ros2_match_s=0.5)
        th.join(5.0)
        assert not th.is_alive()
    finally:
        plant.close()
    assert len(reports) == 1 and reports[0]["acknowledged"] and reports[0]["direct"]
    assert stop_box and stop_box[0].event.kind == "estop" and stop_box[0].event.reason == "test e-stop"
    after = [r for r in em.received if r["t_recv"] + em.t0 >= t_trigger]
    safe = [i for i, r in enumerate(after) if tuple(r["p_ref"]) == SAFE]
    assert safe, "the emulator received no safe command after the e-stop"
    # a command sent just before the trigger may still be in flight; everything from the first safe one on is safe.
    # How soon the safe command arrives is a figure, not a test: `softmpc bench hardware` measures it (0.7–1.1 ms
    # here, against one 20 ms control period).
    after = after[safe[0] :]
    # nothing but the safe command reached the robot afterwards, and the robot latched the e-stop
    assert all(tuple(r["p_ref"]) == SAFE for r in after)
    assert em.estopped_at is not None
    assert wait_for(lambda: np.allclose(em.u, SAFE))
    # a latched e-stop refuses a new run until an operator clears it
    with pytest.raises(SafetyStop):
        plant.reset()


def test_malformed_old_and_out_of_range_states_are_rejected_counted_and_never_crash(
    emulator, registry: Path
) -> None:
    _em, transport = emulator("udp", "malformed")
    plant = hardware(transport, registry, watchdog_s=0.5)
    rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        plant.reset()
        link = plant.link
        assert isinstance(link, UdpControllerLink)
        target = ("127.0.0.1", link.local_port())
        old_state = {"v": 0, "type": "state", "seq": 10**6, "t": 1.0, "p": [8] * 4, "q": [0, 0]}
        bad = [
            b"\x00\x01garbage",
            b"{",
            json.dumps(old_state).encode(),
            json.dumps({"v": PROTOCOL_VERSION, "type": "telemetry"}).encode(),
            json.dumps(
                {"v": PROTOCOL_VERSION, "type": "state", "seq": 1, "t": 1, "p": [8], "q": [0, 0]}
            ).encode(),
            encode(StateMsg(seq=1, t=0.0, p=SAFE, q=(0.0, 0.0))),  # an old sequence number
        ]
        for _ in range(3):
            for data in bad:
                rogue.sendto(data, target)
            plant.step(PUSH, 0.02)
        assert wait_for(lambda: plant.stats()["link"]["rejected_total"] >= 18)
        for _ in range(5):
            plant.step(PUSH, 0.02)
        assert plant.stopped is None  # the run went on
        rej = plant.stats()["link"]["rejected"]
        assert rej["malformed"] == 6 and rej["version"] == 3 and rej["unknown_type"] == 3
        assert rej["invalid_field"] == 3 and rej["stale"] >= 3
        # a state out of the plausible range is a broken sensor: it stops the run and vents
        rogue.sendto(
            json.dumps(
                {"v": 1, "type": "state", "seq": 10**9, "t": 99.0, "p": [8, 8, 8, 9e5], "q": [0, 0]}
            ).encode(),
            target,
        )
        with pytest.raises(SafetyStop) as info:
            for _ in range(50):
                plant.step(PUSH, 0.02)
        assert info.value.event.kind == "invalid_state"
        assert plant.last_sent is not None and plant.last_sent.p_ref == SAFE
    finally:
        rogue.close()
        plant.close()


def test_emulator_rejects_malformed_and_out_of_range_commands(emulator) -> None:
    em, transport = emulator("udp", "robot_side")
    rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        target = (transport.host, transport.port)  # type: ignore[union-attr]
        for data in (
            b"nonsense",
            json.dumps({"v": 1, "type": "command", "seq": 1, "p_ref": [500, 8, 8, 8]}).encode(),
            json.dumps({"v": 1, "type": "command", "seq": 2, "p_ref": [8, 8, 8]}).encode(),
            json.dumps({"v": 9, "type": "command", "seq": 3, "p_ref": [100, 8, 8, 8]}).encode(),
        ):
            rogue.sendto(data, target)
        assert wait_for(lambda: em.link.stats()["rejected_total"] == 4)
        rej = em.link.stats()["rejected"]
        assert rej == {"malformed": 1, "out_of_range": 1, "invalid_field": 1, "version": 1}
        assert em.counts["commands"] == 0 and np.allclose(em.u, SAFE)  # nothing was applied
        assert em._thread is not None and em._thread.is_alive()
    finally:
        rogue.close()


def test_ros2_malformed_messages_are_counted_and_the_run_continues(emulator, registry: Path) -> None:
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    from core.hardware.ros2 import participant
    from core.hardware.ros2_msgs import Float64MultiArray_, JointState_

    _em, transport = emulator("ros2", "ros_malformed")
    assert isinstance(transport, Ros2Config)
    plant = hardware(transport, registry, watchdog_s=0.5)
    try:
        plant.reset()
        dp = participant(transport)
        jw = DataWriter(dp, Topic(dp, transport.topic(transport.joint_topic), JointState_))
        pw = DataWriter(dp, Topic(dp, transport.topic(transport.pressure_topic), Float64MultiArray_))
        for _ in range(3):
            jw.write(JointState_(name=["a", "b"], position=[0.0, 0.0]))  # not our joints
            pw.write(Float64MultiArray_(data=[8.0, 8.0, 8.0]))  # three pressures
            plant.step(PUSH, 0.02)
        assert wait_for(lambda: plant.stats()["link"]["rejected"].get("invalid_field", 0) >= 6)
        for _ in range(5):
            plant.step(PUSH, 0.02)
        assert plant.stopped is None
    finally:
        plant.close()


def test_a_long_hold_is_not_a_stall_but_a_silent_controller_is(emulator, registry: Path) -> None:
    _em, transport = emulator("udp", "stall")
    plant = hardware(transport, registry, watchdog_s=1.0, hold_limit_s=0.3)
    try:
        plant.reset()
        plant.step(PUSH, 0.6)  # a hold longer than the stall limit is what the controller asked for
        assert plant.stopped is None
        plant.step(PUSH, 0.02)
        assert wait_for(lambda: plant.stopped is not None, timeout=3.0)  # then the controller goes quiet
        ev = plant.stopped
        assert ev is not None and ev.kind == "controller_stalled" and ev.detail["overrun_s"] > 0.3
        assert plant.stats()["deadline_misses"] >= 1  # the late command was counted before the stop
        assert plant.last_sent is not None and plant.last_sent.p_ref == SAFE
        with pytest.raises(SafetyStop):
            plant.step(PUSH, 0.02)
    finally:
        plant.close()
