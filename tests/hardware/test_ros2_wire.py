"""The ROS 2 wire format: our IDL types serialise exactly as the ROS 2 message definitions do (XCDR1, little
endian, as rmw_cyclonedds), and a plain Cyclone DDS subscriber with its own type definitions — as a ROS 2 node
would be — sees the commands on the documented topic with the documented type."""

# no `from __future__ import annotations`: cyclonedds reads the live annotations of the IDL classes below

import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

import cyclonedds.idl.types as types
import numpy as np
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.annotations import final
from cyclonedds.qos import Policy, Qos
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from core.hardware.ros2 import participant
from core.hardware.ros2_msgs import (
    Float64MultiArray_,
    Header_,
    JointState_,
    MultiArrayDimension_,
    MultiArrayLayout_,
    Time_,
)
from tests.hardware.conftest import hardware, wait_for


class Cdr:
    """A hand-written XCDR1 little-endian encoder (OMG CDR: primitives aligned to their size from the body)."""

    def __init__(self) -> None:
        self.b = bytearray()

    def align(self, n: int) -> None:
        self.b += b"\0" * ((-len(self.b)) % n)

    def u32(self, v: int) -> None:
        self.align(4)
        self.b += struct.pack("<I", v)

    def i32(self, v: int) -> None:
        self.align(4)
        self.b += struct.pack("<i", v)

    def f64(self, v: float) -> None:
        self.align(8)
        self.b += struct.pack("<d", v)

    def string(self, s: str) -> None:
        data = s.encode() + b"\0"
        self.u32(len(data))
        self.b += data

    def f64_seq(self, vs: list) -> None:
        self.u32(len(vs))
        for v in vs:
            self.f64(v)

    def bytes(self) -> bytes:
        return b"\x00\x01\x00\x00" + bytes(self.b)  # encapsulation: CDR_LE


def test_joint_state_serialises_as_the_ros2_definition() -> None:
    msg = JointState_(
        header=Header_(stamp=Time_(sec=1700000000, nanosec=123456789), frame_id="base"),
        name=["u", "v"],
        position=[0.25, -0.5],
        velocity=[1.5, 2.5],
        effort=[],
    )
    c = Cdr()
    c.i32(1700000000)  # header.stamp.sec
    c.u32(123456789)  # header.stamp.nanosec
    c.string("base")  # header.frame_id
    c.u32(2)  # name[]
    c.string("u")
    c.string("v")
    c.f64_seq([0.25, -0.5])  # position[]
    c.f64_seq([1.5, 2.5])  # velocity[]
    c.f64_seq([])  # effort[]
    assert msg.serialize() == c.bytes()
    assert JointState_.deserialize(c.bytes()) == msg


def test_float64_multi_array_serialises_as_the_ros2_definition() -> None:
    msg = Float64MultiArray_(
        layout=MultiArrayLayout_(dim=[MultiArrayDimension_("p_ref_kpa", 4, 4)], data_offset=0),
        data=[8.0, 100.0, 200.5, 400.0],
    )
    c = Cdr()
    c.u32(1)  # layout.dim[]
    c.string("p_ref_kpa")  # dim.label
    c.u32(4)  # dim.size
    c.u32(4)  # dim.stride
    c.u32(0)  # layout.data_offset
    c.f64_seq([8.0, 100.0, 200.5, 400.0])  # data[]
    assert msg.serialize() == c.bytes()


# A subscriber's own definitions, written from the ROS 2 .msg files (not imported from softmpc).
@dataclass
@final
class RosTime(IdlStruct, typename="builtin_interfaces.msg.dds_.Time_"):
    sec: types.int32 = 0
    nanosec: types.uint32 = 0


@dataclass
@final
class RosDim(IdlStruct, typename="std_msgs.msg.dds_.MultiArrayDimension_"):
    label: str = ""
    size: types.uint32 = 0
    stride: types.uint32 = 0


@dataclass
@final
class RosLayout(IdlStruct, typename="std_msgs.msg.dds_.MultiArrayLayout_"):
    dim: types.sequence[RosDim] = field(default_factory=list)
    data_offset: types.uint32 = 0


@dataclass
@final
class RosFloat64MultiArray(IdlStruct, typename="std_msgs.msg.dds_.Float64MultiArray_"):
    layout: RosLayout = field(default_factory=RosLayout)
    data: types.sequence[types.float64] = field(default_factory=list)


def test_a_plain_dds_subscriber_sees_the_commands_on_the_documented_topic(emulator, registry: Path) -> None:
    _em, transport = emulator("ros2", "plain_sub")
    participant(transport)  # the loopback domain configuration of this test's domain
    dp = DomainParticipant(transport.domain_id)  # a participant of its own, like a separate ROS 2 node
    topic = Topic(dp, "rt/t_plain_sub/pressure_command", RosFloat64MultiArray)
    assert topic.get_type_name() == "std_msgs::msg::dds_::Float64MultiArray_"
    # the ROS 2 default subscription profile: reliable, keep last 10
    reader = DataReader(dp, topic, qos=Qos(Policy.Reliability.Reliable(0), Policy.History.KeepLast(10)))
    plant = hardware(transport, registry, watchdog_s=0.5)
    got: list = []
    try:
        plant.reset()
        assert wait_for(lambda: reader.get_subscription_matched_status().current_count > 0)
        for _ in range(10):
            plant.step(np.array([120.0, 8.0, 60.0, 8.0]), 0.02)
            got += reader.take(20)
        time.sleep(0.05)
        got += reader.take(20)
    finally:
        plant.close()
    cmds = [m for m in got if isinstance(m, RosFloat64MultiArray)]
    assert len(cmds) >= 8
    assert any(list(m.data) == [120.0, 8.0, 60.0, 8.0] for m in cmds)
    m = cmds[-2]
    assert m.layout.dim[0].label == "p_ref_kpa" and m.layout.dim[0].size == 4 and len(m.data) == 4
    assert m.layout.dim[1].label.startswith("softmpc:seq=")


def test_the_emulator_publishes_standard_joint_states(emulator) -> None:
    _em, transport = emulator("ros2", "plain_js")
    participant(transport)
    dp = DomainParticipant(transport.domain_id)
    topic = Topic(dp, "rt/t_plain_js/joint_states", JointState_)
    assert topic.get_type_name() == "sensor_msgs::msg::dds_::JointState_"
    reader = DataReader(dp, topic, qos=Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(50)))
    got: list = []
    assert wait_for(lambda: bool(got.extend(reader.take(50))) or len(got) > 5)
    js = got[-1]
    assert list(js.name) == ["u", "v"] and len(js.position) == 2 and len(js.velocity) == 2
    assert abs(js.header.stamp.sec - time.time()) < 60  # ROS stamps are wall time
