"""The e-stop path from any process (the REST API, the dashboard, the viser panel, a terminal) to the robot.

A hardware run lives in a worker process. While connected, its :class:`~core.hardware.plant.HardwarePlant`
listens on a loopback control socket and writes a registry entry ``<registry>/<pid>-<id>.json`` holding that
port, a random token and how to reach the robot directly. :func:`trigger_estop` then, for every live entry:

1. sends ``{"v": 1, "type": "estop", "token": ..., "reason": ...}`` to the control socket: the plant's listener
   thread (not the controller's thread, which may be busy computing) sends the safe command on the plant's own
   transport at once, latches it (every later command is the safe one) and stops the run with an "estop"
   record; it answers ``{"type": "estop_ack", ...}``;
2. sends the safe command straight to the robot as well (UDP: a ``command`` with ``"estop": true``, which a robot
   latches; ROS 2: the safe pressures on the command topic), so the robot vents even if the worker is hung.
   It goes second so that it is the last command the robot sees even if the worker had one in flight.

Measured (``softmpc bench hardware``): about 1 ms from the call to the robot receiving the safe command, at
most 8.5 ms on a machine loaded 8× with a worker holding the GIL; the control period is 10–20 ms.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import socket
import time
from pathlib import Path
from typing import Any

from core.hardware.protocol import CommandMsg, encode

ESTOP_TYPE = "estop"


def default_registry_dir() -> Path:
    """``$SOFTMPC_HARDWARE_REGISTRY``, else ``<$SOFTMPC_DATA_DIR or var>/hardware`` (the service's data dir)."""
    env = os.environ.get("SOFTMPC_HARDWARE_REGISTRY")
    if env:
        return Path(env).expanduser().resolve()
    return (Path(os.environ.get("SOFTMPC_DATA_DIR") or "var").expanduser() / "hardware").resolve()


def new_token() -> str:
    return secrets.token_hex(16)


def register(registry_dir: Path, entry: dict[str, Any]) -> Path:
    """Write ``entry`` (must hold ``control_port`` and ``token``) atomically; returns the file."""
    registry_dir.mkdir(parents=True, exist_ok=True)
    path = registry_dir / f"{os.getpid()}-{secrets.token_hex(4)}.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({**entry, "pid": os.getpid(), "registered": time.time()}))
    tmp.chmod(0o600)
    tmp.replace(path)
    return path


def unregister(path: Path | None) -> None:
    if path is not None:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def active_entries(registry_dir: Path | None = None) -> list[dict[str, Any]]:
    """Registry entries of live processes (entries of dead ones are removed)."""
    registry_dir = registry_dir or default_registry_dir()
    out = []
    for path in sorted(registry_dir.glob("*.json")) if registry_dir.is_dir() else []:
        try:
            entry = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if not _alive(int(entry.get("pid", -1))):
            unregister(path)
            continue
        entry["file"] = str(path)
        out.append(entry)
    return out


def _direct_udp(entry: dict[str, Any], reason: str) -> None:
    robot = entry["robot"]
    cmd = CommandMsg(seq=0, p_ref=tuple(entry["safe_pressure_kpa"]), estop=True, reason=reason[:200])  # type: ignore[arg-type]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        data = encode(cmd)
        for _ in range(2):  # UDP may drop one; the robot latches the first it gets
            sock.sendto(data, (robot["host"], int(robot["port"])))


def _direct_ros2(entry: dict[str, Any], reason: str, wait_s: float) -> None:
    from core.hardware.ros2 import command_qos, command_to_ros, participant
    from core.hardware.transport import Ros2Config

    config = Ros2Config(**entry["robot"])
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    from core.hardware.ros2 import Float64MultiArray_

    dp = participant(config)
    writer = DataWriter(
        dp, Topic(dp, config.topic(config.command_topic), Float64MultiArray_), qos=command_qos()
    )
    deadline = time.monotonic() + wait_s
    while writer.get_publication_matched_status().current_count == 0 and time.monotonic() < deadline:
        time.sleep(0.002)  # a fresh writer must be matched with the robot's reader or the sample goes nowhere
    cmd = CommandMsg(seq=0, p_ref=tuple(entry["safe_pressure_kpa"]), estop=True, reason=reason[:200])  # type: ignore[arg-type]
    writer.write(command_to_ros(cmd))
    time.sleep(0.01)  # let the reliable writer deliver before it is deleted


def trigger_estop(
    registry_dir: Path | None = None,
    reason: str = "e-stop",
    *,
    direct: bool = True,
    ack_timeout_s: float = 0.05,
    ros2_match_s: float = 0.5,
) -> list[dict[str, Any]]:
    """E-stop every registered hardware run. Returns one report per run (delivery, acknowledgement, errors)."""
    reports = []
    for entry in active_entries(registry_dir):
        report: dict[str, Any] = {"pid": entry["pid"], "name": entry.get("name", ""), "sent_s": time.time()}
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.settimeout(ack_timeout_s)
            msg = {"v": 1, "type": ESTOP_TYPE, "token": entry["token"], "reason": reason[:200]}
            t0 = time.monotonic()
            try:
                sock.sendto(json.dumps(msg).encode(), ("127.0.0.1", int(entry["control_port"])))
                data, _ = sock.recvfrom(4096)
                ack = json.loads(data)
                report["acknowledged"] = ack.get("type") == "estop_ack"
                report["ack_s"] = time.monotonic() - t0
            except (OSError, json.JSONDecodeError) as exc:
                report["acknowledged"] = False
                report["error"] = f"control socket: {type(exc).__name__}"
        if direct and entry.get("robot"):
            try:
                if entry["robot"].get("kind") == "ros2":
                    _direct_ros2(entry, reason, ros2_match_s)
                else:
                    _direct_udp(entry, reason)
                report["direct"] = True
            except Exception as exc:  # report, never raise: the other runs must be stopped too
                report["direct"] = False
                report["direct_error"] = f"{type(exc).__name__}: {exc}"
        reports.append(report)
    return reports
