"""The one plant interface: analytical model, virtual rig, learned-model plant and a real robot's driver.

A plant is advanced with a command held for a duration (zero-order hold). It reports what its sensors report
(:meth:`Plant.measure`, :meth:`Plant.drain_samples`) and, where there is one, its true state on a separate
channel (:meth:`Plant.ground_truth`) that evaluation code may read and a controller may not.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Sample:
    """One sensor sample.

    t: sensor timestamp (s, plant clock); x: (8,) state as measured ``[kPa x4, rad/s x2, rad x2]``;
    u: (4,) the command in effect (kPa).
    """

    t: float
    x: np.ndarray
    u: np.ndarray


class Plant(abc.ABC):
    """Abstract plant. Implementations clamp commands to 8–400 kPa before they reach the dynamics."""

    #: Name recorded with results ("analytical", "rig", "learned", "hardware").
    kind: str = "plant"
    #: Internal time step (s): 1e-3 for simulated plants, 0.02 for the learned plant.
    dt: float = 1e-3

    @abc.abstractmethod
    def reset(self, x0: np.ndarray | None = None, *, seed: int | None = None) -> Sample:
        """Reset to ``x0`` (8,) (default: 8 kPa, at rest, straight); reseed every random draw; return a sample."""

    @abc.abstractmethod
    def step(self, u: np.ndarray, duration: float) -> Sample:
        """Hold command ``u`` (4,) kPa for ``duration`` seconds; return the latest sensor sample."""

    @abc.abstractmethod
    def measure(self) -> Sample:
        """The latest sensor sample (what a controller may see)."""

    def drain_samples(self) -> list[Sample]:
        """All sensor samples since the last call (irregular timestamps on a rig or robot)."""
        return [self.measure()]

    def ground_truth(self) -> np.ndarray | None:
        """The true state (8,) where the plant has one, else ``None``. Never for a controller."""
        return None

    @property
    @abc.abstractmethod
    def t(self) -> float:
        """The plant's current time (s)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release resources (sockets, processes). Safe to call twice."""

    def describe(self) -> dict[str, object]:
        """Every parameter needed to reproduce this plant (recorded with datasets and experiments)."""
        return {"kind": self.kind, "dt": self.dt}
