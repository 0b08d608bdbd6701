"""A robot as a plant spec: the link and safety settings a request may give; server paths come from the caller.

:class:`HardwarePlantSpec` holds every :class:`~core.hardware.plant.HardwareConfig` field except the e-stop
registry directory and the safety event log: those are the service's (its settings) or the CLI user's, passed in
the :class:`~core.plants.registry.PlantContext`, so that a request can never hide a run from the e-stop or write a
file anywhere. Registers the ``hardware`` plant kind.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from core.data.format import Dataset
from core.hardware.plant import HardwareConfig, HardwarePlant
from core.hardware.safety import SafetyConfig
from core.hardware.transport import TransportConfig, UdpConfig
from core.plants.registry import PlantContext, register_plant
from core.progress import ProgressCallback


class HardwarePlantSpec(BaseModel):
    """A robot over UDP or ROS 2 behind the safety layer (docs/hardware.md); runs in real time."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    plant: Literal["hardware"] = "hardware"
    name: str = Field("robot", max_length=200, description="Name recorded with results")
    transport: TransportConfig = Field(default_factory=UdpConfig)
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    rate_hz: float = Field(400.0, gt=0, le=10_000, description="The robot's nominal state rate (Hz)")
    connect_timeout_s: float = Field(5.0, gt=0, le=600, description="reset() fails if no state arrives (s)")
    settle_s: float = Field(
        0.0, ge=0, le=600, description="reset() holds the initial pressures this long (s)"
    )
    keepalive_s: float = Field(
        0.05, gt=0, le=10, description="Re-send the held command at least this often (s)"
    )
    velocity_filter: float = Field(
        0.5,
        gt=0,
        le=1,
        description="When the robot sends no velocities: low-pass weight of the new difference",
    )
    estop_listener: bool = Field(True, description="Listen on a loopback control socket for the e-stop")

    def config(self, context: PlantContext | None = None) -> HardwareConfig:
        """The :class:`HardwareConfig`, with the registry and event log of ``context`` (defaults otherwise)."""
        ctx = context or PlantContext()
        return HardwareConfig.model_validate(
            {
                **self.model_dump(exclude={"plant"}),
                "registry_dir": str(ctx.estop_registry_dir) if ctx.estop_registry_dir else None,
                "event_log": str(ctx.event_log) if ctx.event_log else None,
            }
        )

    def collect_runs(
        self,
        runs: int,
        duration_s: float,
        seed: int,
        *,
        signal: dict[str, Any] | None = None,
        progress: ProgressCallback | None = None,
        context: PlantContext | None = None,
    ) -> Dataset:
        """Section 2.4 on the robot: square-wave commands through the safety layer, its own timestamps,
        resampled to the 1 ms grid (:func:`core.hardware.collect.collect_dataset`)."""
        from core.hardware.collect import collect_dataset

        robot = HardwarePlant(self.config(context))
        try:
            return collect_dataset(robot, runs, duration_s, seed, signal=signal, progress=progress)
        finally:
            robot.close()


def build_hardware_plant(spec: HardwarePlantSpec, context: PlantContext) -> HardwarePlant:
    return HardwarePlant(spec.config(context))


register_plant("hardware", HardwarePlantSpec, build_hardware_plant)
