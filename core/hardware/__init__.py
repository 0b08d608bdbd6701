"""Real robots: a hardware plant over the UDP protocol or ROS 2, the safety layer, the e-stop path and the robot
emulator (docs/hardware.md, docs/udp-protocol.md).

Public surface: :class:`core.hardware.plant.HardwarePlant` / ``HardwareConfig``, :mod:`core.hardware.safety`,
:func:`core.hardware.estop.trigger_estop`, :class:`core.hardware.emulator.RobotEmulator`,
:func:`core.hardware.collect.collect_dataset`. Importing this package imports nothing heavy: the ROS 2 transport
needs the optional ``cyclonedds`` only when it is used.
"""
