"""The ROS 2 message types softmpc speaks, as Cyclone DDS IDL structs (field for field the ROS 2 definitions).

No ``from __future__ import annotations`` here: cyclonedds resolves the field types from live annotations.
DDS type names are ``<pkg>::msg::dds_::<Type>_`` (the ``typename`` with dots becomes ``::`` on the wire).
"""

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cyclonedds.idl.types as types
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.annotations import final

if TYPE_CHECKING:  # the type checker sees plain lists; cyclonedds sees its unbounded IDL sequences
    seq = list
else:
    seq = types.sequence


@dataclass
@final
class Time_(IdlStruct, typename="builtin_interfaces.msg.dds_.Time_"):
    sec: types.int32 = 0
    nanosec: types.uint32 = 0


@dataclass
@final
class Header_(IdlStruct, typename="std_msgs.msg.dds_.Header_"):
    stamp: Time_ = field(default_factory=Time_)
    frame_id: str = ""


@dataclass
@final
class JointState_(IdlStruct, typename="sensor_msgs.msg.dds_.JointState_"):
    header: Header_ = field(default_factory=Header_)
    name: seq[str] = field(default_factory=list)
    position: seq[types.float64] = field(default_factory=list)
    velocity: seq[types.float64] = field(default_factory=list)
    effort: seq[types.float64] = field(default_factory=list)


@dataclass
@final
class MultiArrayDimension_(IdlStruct, typename="std_msgs.msg.dds_.MultiArrayDimension_"):
    label: str = ""
    size: types.uint32 = 0
    stride: types.uint32 = 0


@dataclass
@final
class MultiArrayLayout_(IdlStruct, typename="std_msgs.msg.dds_.MultiArrayLayout_"):
    dim: seq[MultiArrayDimension_] = field(default_factory=list)
    data_offset: types.uint32 = 0


@dataclass
@final
class Float64MultiArray_(IdlStruct, typename="std_msgs.msg.dds_.Float64MultiArray_"):
    layout: MultiArrayLayout_ = field(default_factory=MultiArrayLayout_)
    data: seq[types.float64] = field(default_factory=list)
