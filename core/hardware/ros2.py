"""The ROS 2 transport over Cyclone DDS (PyPI ``cyclonedds``; no ROS installation needed).

ROS 2 topic ``/<ns>/<name>`` is the DDS topic ``rt/<ns>/<name>``; ROS 2 type ``pkg/msg/Type`` is the DDS type
``pkg::msg::dds_::Type_``. The IDL structs below match the ROS 2 message definitions field for field (and are
serialised as XCDR1, little endian, as rmw_cyclonedds does), so a ROS 2 node interoperates without a bridge:

* ``builtin_interfaces/msg/Time``: ``int32 sec``, ``uint32 nanosec``
* ``std_msgs/msg/Header``: ``builtin_interfaces/Time stamp``, ``string frame_id``
* ``sensor_msgs/msg/JointState``: ``Header header``, ``string[] name``, ``float64[] position``,
  ``float64[] velocity``, ``float64[] effort``
* ``std_msgs/msg/MultiArrayDimension``: ``string label``, ``uint32 size``, ``uint32 stride``
* ``std_msgs/msg/MultiArrayLayout``: ``MultiArrayDimension[] dim``, ``uint32 data_offset``
* ``std_msgs/msg/Float64MultiArray``: ``MultiArrayLayout layout``, ``float64[] data``

Topics (defaults, namespace ``softmpc``): robot → lab ``/softmpc/joint_states`` (JointState, names ``u``, ``v``,
positions rad, velocities rad/s when the robot has them, header stamp = the robot's sample time) and
``/softmpc/pressures`` (Float64MultiArray, 4 kPa, published just before the JointState of the same sample);
lab → robot ``/softmpc/pressure_command`` (Float64MultiArray, 4 kPa; layout 4×1 whose second dimension's label
``softmpc:seq=<n>;state_ns=<stamp>`` or ``softmpc:estop`` carries bookkeeping a consumer reading ``data[0:4]``
may ignore). QoS: states best effort, keep last 10 (ROS 2's sensor-data profile); commands reliable, keep last 1,
volatile (a ROS 2 subscriber with the default or the sensor-data profile matches both).
"""

from __future__ import annotations

import re
import threading
import time
from dataclasses import dataclass
from typing import Any

from core.hardware.protocol import (
    CommandMsg,
    Decoder,
    ProtocolError,
    StateMsg,
    validate_command,
    validate_state,
)
from core.hardware.transport import (
    CommandCallback,
    ControllerLink,
    RejectCallback,
    RobotLink,
    Ros2Config,
    StateCallback,
)

try:  # the ROS 2 transport needs the optional dependency `cyclonedds` (pip install 'softmpc[ros2]')
    from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.domain import Domain, DomainParticipant
    from cyclonedds.internal import InvalidSample
    from cyclonedds.pub import DataWriter
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration

    from core.hardware.ros2_msgs import (
        Float64MultiArray_,
        Header_,
        JointState_,
        MultiArrayDimension_,
        MultiArrayLayout_,
        Time_,
    )

    HAVE_CYCLONEDDS = True
except ImportError:  # pragma: no cover - exercised only without the optional dependency
    HAVE_CYCLONEDDS = False


def require_cyclonedds() -> None:
    if not HAVE_CYCLONEDDS:
        raise RuntimeError(
            "the ROS 2 transport needs the Python package cyclonedds: pip install 'softmpc[ros2]'"
        )


def stamp_to_s(sec: int, nanosec: int) -> float:
    return sec + nanosec * 1e-9


def s_to_stamp(t: float) -> tuple[int, int]:
    ns = round(t * 1e9)
    return ns // 1_000_000_000, ns % 1_000_000_000


_LABEL = re.compile(r"softmpc:(?:seq=(?P<seq>\d+);state_ns=(?P<state>-?\d+)|(?P<estop>estop))")


def command_to_ros(cmd: CommandMsg, state_stamp_ns: int = -1) -> Float64MultiArray_:
    """A command as std_msgs/Float64MultiArray: data = 4 kPa, layout 4×1 with bookkeeping in dim[1].label."""
    tag = "softmpc:estop" if cmd.estop else f"softmpc:seq={cmd.seq};state_ns={state_stamp_ns}"
    layout = MultiArrayLayout_(
        dim=[MultiArrayDimension_("p_ref_kpa", 4, 4), MultiArrayDimension_(tag, 1, 1)], data_offset=0
    )
    return Float64MultiArray_(layout=layout, data=[float(x) for x in cmd.p_ref])


def command_from_ros(msg: Any, fallback_seq: int) -> tuple[CommandMsg, int]:
    """Parse a command message (any layout: data[offset:offset+4]); returns (command, state stamp ns or -1)."""
    off = int(msg.layout.data_offset)
    data = list(msg.data)[off : off + 4]
    if len(data) != 4:
        raise ProtocolError("invalid_field", f"command needs 4 values after data_offset, got {len(data)}")
    seq, state_ns, estop = fallback_seq, -1, False
    for dim in msg.layout.dim:
        m = _LABEL.fullmatch(dim.label)
        if m:
            if m.group("estop"):
                estop = True
            else:
                seq, state_ns = int(m.group("seq")), int(m.group("state"))
    cmd = CommandMsg(seq=seq, p_ref=(data[0], data[1], data[2], data[3]), estop=estop, reason="ros2 estop")
    return validate_command(cmd), state_ns


# ------------------------------------------------------------------------------------------ participants

_domains: dict[int, Any] = {}
_participants: dict[int, Any] = {}
_dds_lock = threading.Lock()


def loopback_config_xml(interface: str) -> str:
    """A Cyclone DDS configuration that keeps discovery and data on ``interface`` (unicast on loopback)."""
    peers = '<Peers><Peer Address="127.0.0.1"/></Peers>' if interface in ("lo", "lo0") else ""
    multicast = "false" if interface in ("lo", "lo0") else "default"
    return (
        '<CycloneDDS><Domain Id="any"><General><Interfaces>'
        f'<NetworkInterface name="{interface}"/></Interfaces>'
        f"<AllowMulticast>{multicast}</AllowMulticast></General>"
        "<Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>60</MaxAutoParticipantIndex>"
        f"{peers}</Discovery></Domain></CycloneDDS>"
    )


def participant(config: Ros2Config) -> Any:
    """One DomainParticipant per domain id per process (shared by every link in the process)."""
    require_cyclonedds()
    with _dds_lock:
        dp = _participants.get(config.domain_id)
        if dp is None:
            if config.network_interface and config.domain_id not in _domains:
                _domains[config.domain_id] = Domain(
                    config.domain_id, loopback_config_xml(config.network_interface)
                )
            dp = DomainParticipant(config.domain_id)
            _participants[config.domain_id] = dp
        return dp


def state_qos() -> Any:
    return Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(10), Policy.Durability.Volatile)


def command_qos() -> Any:
    return Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)),
        Policy.History.KeepLast(1),
        Policy.Durability.Volatile,
    )


@dataclass
class _Topics:
    joint: Any
    pressure: Any
    command: Any


def _topics(config: Ros2Config) -> _Topics:
    dp = participant(config)
    with _dds_lock:
        return _Topics(
            Topic(dp, config.topic(config.joint_topic), JointState_),
            Topic(dp, config.topic(config.pressure_topic), Float64MultiArray_),
            Topic(dp, config.topic(config.command_topic), Float64MultiArray_),
        )


def _reader_loop(stop: threading.Event, readers: list[tuple[Any, Any]], errors: Decoder) -> None:
    """Wait on the readers' conditions and hand every sample to its handler (on this thread)."""
    dp = readers[0][0].participant
    ws = WaitSet(dp)
    conds = []
    for reader, _ in readers:
        cond = ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Any)
        ws.attach(cond)
        conds.append(cond)
    try:
        while not stop.is_set():
            ws.wait(duration(milliseconds=50))
            for reader, handle in readers:
                for sample in reader.take(64):
                    if isinstance(sample, InvalidSample):  # an instance disposed (a writer left), no data
                        continue
                    try:
                        handle(sample, time.monotonic())
                    except Exception as exc:  # whatever arrives, the receive loop must survive it
                        errors.reject(ProtocolError("malformed", f"{type(exc).__name__}: {exc}"))
    finally:
        for cond in conds:
            ws.detach(cond)


class Ros2ControllerLink(ControllerLink):
    """Lab side over ROS 2: subscribes to the joint states and pressures, publishes pressure commands."""

    def __init__(self, config: Ros2Config) -> None:
        super().__init__()
        require_cyclonedds()
        self.config = config
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._writer: Any = None
        self._readers: list[Any] = []
        self._pressures: tuple[float, float, float, float] | None = None
        self._applied: tuple[float, float, float, float] | None = None
        self._seq = 0
        self._lock = threading.Lock()
        self.incomplete = 0
        #: local state seq → header stamp (ns) of recent states, so a command can name the state it answers
        self._stamps: dict[int, int] = {}
        self._last_ns: int | None = None

    def start(self, on_state: StateCallback, on_reject: RejectCallback | None = None) -> None:
        topics = _topics(self.config)
        dp = participant(self.config)
        self._writer = DataWriter(dp, topics.command, qos=command_qos())
        joint_reader = DataReader(dp, topics.joint, qos=state_qos())
        pressure_reader = DataReader(dp, topics.pressure, qos=state_qos())
        self._readers = [joint_reader, pressure_reader]
        u_name, v_name = self.config.joint_names

        def reject(exc: ProtocolError) -> None:
            self.decoder.reject(exc)
            if on_reject is not None:
                on_reject(exc)

        def on_pressure(msg: Any, t_recv: float) -> None:
            off = int(msg.layout.data_offset)
            data = list(msg.data)[off:]
            if len(data) not in (4, 8):
                reject(
                    ProtocolError(
                        "invalid_field", f"pressures need 4 (or 4 + 4 applied) values, got {len(data)}"
                    )
                )
                return
            self._pressures = (data[0], data[1], data[2], data[3])
            self._applied = (data[4], data[5], data[6], data[7]) if len(data) == 8 else None

        def on_joint(msg: Any, t_recv: float) -> None:
            try:
                names = list(msg.name)
                if u_name not in names or v_name not in names or len(msg.position) != len(names):
                    raise ProtocolError("invalid_field", f"JointState must name {u_name!r} and {v_name!r}")
                iu, iv = names.index(u_name), names.index(v_name)
                dq = (msg.velocity[iu], msg.velocity[iv]) if len(msg.velocity) == len(names) else None
                if self._pressures is None:
                    self.incomplete += 1
                    return
                t = stamp_to_s(msg.header.stamp.sec, msg.header.stamp.nanosec)
                self._seq += 1
                state = validate_state(
                    StateMsg(
                        seq=self._seq,
                        t=t,
                        p=self._pressures,
                        q=(msg.position[iu], msg.position[iv]),
                        dq=dq,
                        p_applied=self._applied,
                    )
                )
                # ROS has no sequence numbers: order by stamp (in ns, so one sample cannot be seen twice)
                stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                if self._last_ns is not None and stamp_ns <= self._last_ns:
                    if self._last_ns - stamp_ns < 1_000_000_000:
                        raise ProtocolError("stale", "JointState stamp did not increase")
                    self.decoder.restarts += 1  # the robot's clock went back by more than 1 s: it restarted
                self._last_ns = stamp_ns
                self._stamps[self._seq] = stamp_ns
                self._stamps.pop(self._seq - 400, None)
            except ProtocolError as exc:
                exc.msg_type = "state"  # a JointState (with its pressures) is the state message
                reject(exc)
                return
            with self.decoder._lock:
                self.decoder.accepted["state"] += 1
            on_state(state, t_recv)

        self._thread = threading.Thread(
            target=_reader_loop,
            args=(self._stop, [(joint_reader, on_joint), (pressure_reader, on_pressure)], self.decoder),
            name="ros2-controller-rx",
            daemon=True,
        )
        self._thread.start()

    def send(self, cmd: CommandMsg) -> None:
        if self._writer is None:
            return
        try:
            self._writer.write(command_to_ros(cmd, self._stamps.get(cmd.state_seq, -1)))
            with self._lock:
                self.sent += 1
        except Exception:  # a DDS error must never take the safety path down
            with self._lock:
                self.send_errors += 1

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        self._writer = None
        self._readers = []

    def describe(self) -> dict[str, Any]:
        return self.config.model_dump()


class Ros2RobotLink(RobotLink):
    """Robot side over ROS 2 (the emulator): publishes pressures + joint states, takes pressure commands."""

    def __init__(self, config: Ros2Config) -> None:
        super().__init__()
        require_cyclonedds()
        self.config = config
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._joint_writer: Any = None
        self._pressure_writer: Any = None
        self._n_cmd = 0
        self.last_heard: float | None = None
        #: wall-clock offset added to robot time for header stamps (ROS stamps are wall time)
        self.epoch = 0.0
        #: state stamp (ns) of the command last received, for latency bookkeeping
        self.last_state_ns = -1

    def start(self, on_command: CommandCallback) -> None:
        topics = _topics(self.config)
        dp = participant(self.config)
        self._joint_writer = DataWriter(dp, topics.joint, qos=state_qos())
        self._pressure_writer = DataWriter(dp, topics.pressure, qos=state_qos())
        reader = DataReader(dp, topics.command, qos=command_qos())

        def on_cmd(msg: Any, t_recv: float) -> None:
            self._n_cmd += 1
            try:
                cmd, state_ns = command_from_ros(msg, self._n_cmd)
                if not cmd.estop:
                    self.decoder.check_sequence("command", cmd.seq)
            except ProtocolError as exc:
                self.decoder.reject(exc)
                return
            with self.decoder._lock:
                self.decoder.accepted["command"] += 1
            self.last_heard = t_recv
            self.last_state_ns = state_ns
            on_command(cmd, t_recv)

        self._thread = threading.Thread(
            target=_reader_loop,
            args=(self._stop, [(reader, on_cmd)], self.decoder),
            name="ros2-robot-rx",
            daemon=True,
        )
        self._thread.start()

    def publish(self, state: StateMsg) -> bool:
        if self._joint_writer is None:
            return False
        sec, nsec = s_to_stamp(self.epoch + state.t)
        u_name, v_name = self.config.joint_names
        if state.p_applied is not None:  # 2×4: measured pressures, then the command in effect
            dims = [MultiArrayDimension_("measured_applied", 2, 8), MultiArrayDimension_("p_kpa", 4, 4)]
            data = [*state.p, *state.p_applied]
        else:
            dims, data = [MultiArrayDimension_("p_kpa", 4, 4)], list(state.p)
        self._pressure_writer.write(
            Float64MultiArray_(layout=MultiArrayLayout_(dim=dims, data_offset=0), data=data)
        )
        self._joint_writer.write(
            JointState_(
                header=Header_(stamp=Time_(sec, nsec), frame_id="base"),
                name=[u_name, v_name],
                position=list(state.q),
                velocity=list(state.dq) if state.dq is not None else [],
                effort=[],
            )
        )
        self.sent += 1
        return True

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        self._joint_writer = self._pressure_writer = None

    def address(self) -> dict[str, Any]:
        return {
            "transport": "ros2",
            "domain_id": self.config.domain_id,
            "joint_topic": self.config.ros_topic(self.config.joint_topic),
            "pressure_topic": self.config.ros_topic(self.config.pressure_topic),
            "command_topic": self.config.ros_topic(self.config.command_topic),
        }
