"""The transport factory: the controller's and the robot's side of a link, by transport kind (UDP here; ROS 2 from
:mod:`core.hardware.ros2`, imported only when used: it needs the optional Cyclone DDS)."""

from __future__ import annotations

from core.hardware.transport import (
    ControllerLink,
    RobotLink,
    Ros2Config,
    UdpConfig,
    UdpControllerLink,
    UdpRobotLink,
)


def make_controller_link(config: UdpConfig | Ros2Config, name: str = "softmpc") -> ControllerLink:
    """The controller side of the transport ``config`` describes."""
    if isinstance(config, UdpConfig):
        return UdpControllerLink(config, name)
    from core.hardware.ros2 import Ros2ControllerLink

    return Ros2ControllerLink(config)


def make_robot_link(config: UdpConfig | Ros2Config, name: str = "robot", rate_hz: float = 400.0) -> RobotLink:
    """The robot side of the transport ``config`` describes (for the emulator)."""
    if isinstance(config, UdpConfig):
        return UdpRobotLink(config, name, rate_hz)
    from core.hardware.ros2 import Ros2RobotLink

    return Ros2RobotLink(config)
