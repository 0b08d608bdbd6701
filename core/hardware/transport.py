"""Transports between the lab computer (controller side) and a robot (robot side): the UDP protocol here,
ROS 2 in :mod:`core.hardware.ros2`. Both deliver :class:`~core.hardware.protocol.StateMsg` to the controller and
:class:`~core.hardware.protocol.CommandMsg` to the robot, so the plant and the emulator never see the wire.

Receive callbacks run on the transport's own thread and get ``(message, t_recv)`` with ``t_recv`` from
``time.monotonic()``. Bad input is counted by the transport's :class:`~core.hardware.protocol.Decoder` and
handed to ``on_reject``; it never raises into the receive loop.
"""

from __future__ import annotations

import abc
import socket
import threading
import time
from collections.abc import Callable
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from core.hardware.protocol import (
    CommandMsg,
    Decoder,
    HeartbeatMsg,
    HelloMsg,
    ProtocolError,
    StateMsg,
    encode,
)

StateCallback = Callable[[StateMsg, float], None]
CommandCallback = Callable[[CommandMsg, float], None]
RejectCallback = Callable[[ProtocolError], None]


class UdpConfig(BaseModel):
    """UDP transport: the robot listens on ``host:port``; the controller binds ``local_host:local_port``."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["udp"] = "udp"
    host: str = Field("127.0.0.1", description="Robot address (controller side) or bind address (robot side)")
    port: int = Field(47800, ge=0, le=65535, description="Robot's UDP port (0 on the robot side: any free)")
    local_host: str = Field("0.0.0.0", description="Controller's bind address")
    local_port: int = Field(0, ge=0, le=65535, description="Controller's UDP port (0: any free)")
    heartbeat_s: float = Field(0.2, gt=0, description="Heartbeat period both ways (s)")


class Ros2Config(BaseModel):
    """ROS 2 transport over Cyclone DDS: topics ``/<namespace>/<topic>`` on DDS ``rt/<namespace>/<topic>``."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["ros2"] = "ros2"
    domain_id: int = Field(0, ge=0, le=232, description="ROS_DOMAIN_ID")
    namespace: str = Field(
        "softmpc", pattern=r"^[A-Za-z0-9_/]*$", description="Topic namespace ('' for none)"
    )
    joint_topic: str = Field("joint_states", description="sensor_msgs/msg/JointState from the robot")
    pressure_topic: str = Field(
        "pressures", description="std_msgs/msg/Float64MultiArray (4 kPa) from the robot"
    )
    command_topic: str = Field(
        "pressure_command", description="std_msgs/msg/Float64MultiArray (4 kPa) to the robot"
    )
    joint_names: tuple[str, str] = Field(("u", "v"), description="JointState names of the two axes")
    network_interface: str | None = Field(
        None, description="Restrict DDS to this interface (e.g. 'lo' for loopback); None: Cyclone's default"
    )

    def topic(self, name: str) -> str:
        """The DDS topic name of ROS 2 topic ``name`` (``rt/<ns>/<name>``)."""
        ns = self.namespace.strip("/")
        return f"rt/{ns}/{name}" if ns else f"rt/{name}"

    def ros_topic(self, name: str) -> str:
        ns = self.namespace.strip("/")
        return f"/{ns}/{name}" if ns else f"/{name}"


TransportConfig = Annotated[UdpConfig | Ros2Config, Field(discriminator="kind")]


class ControllerLink(abc.ABC):
    """The lab side of a transport."""

    def __init__(self) -> None:
        self.decoder = Decoder()
        self.sent = 0
        self.send_errors = 0

    @abc.abstractmethod
    def start(self, on_state: StateCallback, on_reject: RejectCallback | None = None) -> None:
        """Open the link and start delivering states."""

    @abc.abstractmethod
    def send(self, cmd: CommandMsg) -> None:
        """Send one command (thread-safe; never raises on a transient network error, counts it)."""

    def heartbeat(self, seq: int) -> None:  # noqa: B027 - only UDP has one
        """Tell the robot the controller is alive (UDP); a no-op where the transport has its own liveliness."""

    @abc.abstractmethod
    def close(self) -> None:
        """Stop the receive thread and release the sockets. Safe to call twice."""

    @abc.abstractmethod
    def describe(self) -> dict[str, Any]:
        """The configuration (and, where relevant, the bound address) for records and the e-stop registry."""

    def stats(self) -> dict[str, Any]:
        return {**self.decoder.stats(), "sent": self.sent, "send_errors": self.send_errors}


class RobotLink(abc.ABC):
    """The robot side of a transport (used by the emulator; a lab's robot implements the same on its side)."""

    def __init__(self) -> None:
        self.decoder = Decoder()
        self.sent = 0

    @abc.abstractmethod
    def start(self, on_command: CommandCallback) -> None: ...

    @abc.abstractmethod
    def publish(self, state: StateMsg) -> bool:
        """Send one state; False when it went nowhere (UDP: no controller known yet)."""

    @abc.abstractmethod
    def close(self) -> None: ...

    @abc.abstractmethod
    def address(self) -> dict[str, Any]:
        """Where a controller reaches this robot (printed by ``softmpc robot-emulator`` when ready)."""

    def stats(self) -> dict[str, Any]:
        return {**self.decoder.stats(), "sent": self.sent}


def _recv_loop(
    sock: socket.socket,
    stop: threading.Event,
    handle: Callable[[bytes, tuple[str, int], float], None],
) -> None:
    while not stop.is_set():
        try:
            data, addr = sock.recvfrom(65536)
        except TimeoutError:
            continue
        except OSError:
            if stop.is_set():
                return
            time.sleep(0.001)
            continue
        handle(data, addr, time.monotonic())


class UdpControllerLink(ControllerLink):
    """Controller side of the UDP protocol: sends ``hello`` to the robot, then commands and heartbeats."""

    def __init__(self, config: UdpConfig, name: str = "softmpc") -> None:
        super().__init__()
        self.config = config
        self.name = name
        self.session = f"{name}-{time.time_ns()}"
        self._sock: socket.socket | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.robot_hello: HelloMsg | None = None

    @property
    def robot_addr(self) -> tuple[str, int]:
        return (self.config.host, self.config.port)

    def start(self, on_state: StateCallback, on_reject: RejectCallback | None = None) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((self.config.local_host, self.config.local_port))
        sock.settimeout(0.05)
        self._sock = sock

        def handle(data: bytes, addr: tuple[str, int], t_recv: float) -> None:
            try:
                msg = self.decoder.decode(data)
            except ProtocolError as exc:
                if on_reject is not None:
                    on_reject(exc)
                return
            if isinstance(msg, StateMsg):
                on_state(msg, t_recv)
            elif isinstance(msg, HelloMsg):
                self.robot_hello = msg
                if msg.role == "robot":
                    self.decoder.reset_sequence()

        self._thread = threading.Thread(
            target=_recv_loop, args=(sock, self._stop, handle), name="udp-controller-rx", daemon=True
        )
        self._thread.start()
        self._send_raw(encode(HelloMsg(role="controller", name=self.name, session=self.session)))

    def _send_raw(self, data: bytes) -> None:
        sock = self._sock
        if sock is None:
            return
        try:
            sock.sendto(data, self.robot_addr)
            with self._lock:
                self.sent += 1
        except OSError:
            with self._lock:
                self.send_errors += 1

    def send(self, cmd: CommandMsg) -> None:
        self._send_raw(encode(cmd))

    def heartbeat(self, seq: int) -> None:
        self._send_raw(encode(HeartbeatMsg(seq=seq, t=time.monotonic())))

    def local_port(self) -> int:
        return self._sock.getsockname()[1] if self._sock is not None else 0

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def describe(self) -> dict[str, Any]:
        return {**self.config.model_dump(), "local_port": self.local_port()}


class UdpRobotLink(RobotLink):
    """Robot side of the UDP protocol: binds ``host:port`` and streams states to the latest controller heard."""

    def __init__(self, config: UdpConfig, name: str = "robot", rate_hz: float = 400.0) -> None:
        super().__init__()
        self.config = config
        self.name = name
        self.rate_hz = rate_hz
        self._sock: socket.socket | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.controller: tuple[str, int] | None = None
        self.last_heard: float | None = None

    def start(self, on_command: CommandCallback) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((self.config.host, self.config.port))
        sock.settimeout(0.05)
        self._sock = sock

        def handle(data: bytes, addr: tuple[str, int], t_recv: float) -> None:
            try:
                msg = self.decoder.decode(data)
            except ProtocolError:
                return
            if isinstance(msg, HelloMsg) and msg.role == "controller":
                if addr != self.controller:
                    self.decoder.reset_sequence()  # a new controller session numbers its commands afresh
                self.controller = addr
                self._send(encode(HelloMsg(role="robot", name=self.name, rate_hz=self.rate_hz)))
            elif isinstance(msg, CommandMsg):
                if msg.estop or self.controller is None:
                    # an e-stop may come from another process (the service); it never takes the stream over
                    self.controller = self.controller or addr
                on_command(msg, t_recv)
            if addr == self.controller:
                self.last_heard = t_recv

        self._thread = threading.Thread(
            target=_recv_loop, args=(sock, self._stop, handle), name="udp-robot-rx", daemon=True
        )
        self._thread.start()

    def _send(self, data: bytes) -> bool:
        if self._sock is None or self.controller is None:
            return False
        try:
            self._sock.sendto(data, self.controller)
            self.sent += 1
            return True
        except OSError:
            return False

    def publish(self, state: StateMsg) -> bool:
        return self._send(encode(state))

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def address(self) -> dict[str, Any]:
        port = self._sock.getsockname()[1] if self._sock is not None else self.config.port
        return {"transport": "udp", "host": self.config.host, "port": port}
