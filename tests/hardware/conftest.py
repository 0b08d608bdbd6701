"""Hardware-path fixtures: the robot emulator on loopback (in process or as a subprocess), unique DDS domains."""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from core.hardware.emulator import EmulatorConfig, RobotEmulator
from core.hardware.plant import HardwareConfig, HardwarePlant
from core.hardware.safety import SafetyConfig
from core.hardware.transport import Ros2Config, UdpConfig
from core.plants.analytical import AnalyticalPlant

ROOT = Path(__file__).resolve().parents[2]
# one DDS domain per test: tests never see each other's topics (ids 100–229, offset by the process id)
_domains = itertools.count((os.getpid() * 7) % 100)


def unique_ros2(tag: str) -> Ros2Config:
    return Ros2Config(domain_id=100 + next(_domains) % 130, namespace=f"t_{tag}", network_interface="lo")


def robot_transport(kind: str, tag: str) -> UdpConfig | Ros2Config:
    """The emulator's side: UDP on a free loopback port, or a fresh ROS 2 domain on loopback."""
    return UdpConfig(host="127.0.0.1", port=0) if kind == "udp" else unique_ros2(tag)


def lab_transport(robot: UdpConfig | Ros2Config, address: dict[str, Any]) -> UdpConfig | Ros2Config:
    """The lab side matching an emulator's address."""
    if isinstance(robot, UdpConfig):
        return UdpConfig(host="127.0.0.1", port=int(address["port"]), local_host="127.0.0.1")
    return robot


def hardware(
    transport: UdpConfig | Ros2Config,
    registry: Path,
    *,
    watchdog_s: float = 0.3,
    hold_limit_s: float = 2.0,
    **kw: Any,
) -> HardwarePlant:
    """A hardware plant for tests. Watchdog and stall limit are looser than the defaults (0.1 s, 0.5 s): the test
    machine is shared and a controller step can take hundreds of ms on it."""
    return HardwarePlant(
        HardwareConfig(
            transport=transport,
            registry_dir=str(registry),
            safety=SafetyConfig(watchdog_s=watchdog_s, hold_limit_s=hold_limit_s),
            **kw,
        )
    )


@pytest.fixture
def registry(tmp_path: Path) -> Path:
    return tmp_path / "registry"


@pytest.fixture
def emulator() -> Iterator[Callable[..., tuple[RobotEmulator, UdpConfig | Ros2Config]]]:
    """Factory: ``emulator(kind, tag, **EmulatorConfig fields)`` starts an in-process emulator of the
    analytical plant and returns it with the lab-side transport config. Stopped at teardown."""
    started: list[RobotEmulator] = []

    def make(kind: str, tag: str, **kw: Any) -> tuple[RobotEmulator, UdpConfig | Ros2Config]:
        robot = robot_transport(kind, tag)
        em = RobotEmulator(AnalyticalPlant(record=False), EmulatorConfig(transport=robot, **kw))
        address = em.start()
        started.append(em)
        return em, lab_transport(robot, address)

    yield make
    for em in started:
        em.stop()


def spawn_emulator(
    kind: str, tag: str, log: Path, extra: list[str] | None = None
) -> tuple[subprocess.Popen[str], UdpConfig | Ros2Config, dict[str, Any]]:
    """``softmpc robot-emulator`` as a subprocess (analytical plant); waits for its ready line."""
    robot = robot_transport(kind, tag)
    args = [
        sys.executable,
        "-m",
        "app.cli.main",
        "robot-emulator",
        "--plant",
        "analytical",
        "--log",
        str(log),
    ]
    if isinstance(robot, UdpConfig):
        args += ["--transport", "udp", "--port", "0"]
    else:
        args += [
            "--transport",
            "ros2",
            "--domain-id",
            str(robot.domain_id),
            "--namespace",
            robot.namespace,
            "--interface",
            "lo",
        ]
    proc = subprocess.Popen(args + (extra or []), cwd=ROOT, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line:
        proc.kill()
        raise RuntimeError("robot-emulator exited before it was ready")
    ready = json.loads(line)
    return proc, lab_transport(robot, ready["address"]), ready["address"]


def read_log(path: Path) -> list[dict[str, Any]]:
    out = []
    for line in path.read_text().splitlines():
        with contextlib.suppress(json.JSONDecodeError):  # a killed process's last line may be cut short
            out.append(json.loads(line))
    return out


def wait_for(pred: Callable[[], bool], timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return pred()
