"""Test plants for the runner: small Plant subclasses around known dynamics."""

from __future__ import annotations

import numpy as np
import torch

from core.plants.base import Plant, Sample
from core.state import clamp_pressure, default_x0


class RelaxPlant(Plant):
    """dt = 1 ms; pressures follow the command at once, angles relax toward gain·(p1 − p2, p3 − p4) with time
    constant ``tau``. The sensors report the true state plus ``offset`` on the angles; every step call is logged.
    """

    kind = "test-relax"
    dt = 1e-3

    def __init__(
        self, gain: float = 0.004, tau: float = 0.05, offset: tuple[float, float] = (0.0, 0.0)
    ) -> None:
        self.gain, self.tau, self.offset = gain, tau, np.array(offset)
        self.calls: list[tuple[np.ndarray, float]] = []
        self._x = default_x0()
        self._n = 0

    @property
    def t(self) -> float:
        return self._n * self.dt

    def reset(self, x0: np.ndarray | None = None, *, seed: int | None = None) -> Sample:
        self._x = default_x0() if x0 is None else np.array(x0, dtype=float)
        self._n = 0
        self.calls = []
        return self.measure()

    def step(self, u: np.ndarray, duration: float) -> Sample:
        u = clamp_pressure(np.asarray(u, dtype=float))
        self.calls.append((u.copy(), duration))
        for _ in range(round(duration / self.dt)):
            target = self.gain * np.array([u[0] - u[1], u[2] - u[3]])
            q = self._x[6:]
            dq = (target - q) / self.tau
            self._x = np.concatenate([u, dq, q + self.dt * dq])
            self._n += 1
        return self.measure()

    def measure(self) -> Sample:
        x = self._x.copy()
        x[6:] += self.offset
        return Sample(self.t, x, self._x[:4].copy())

    def ground_truth(self) -> np.ndarray:
        return self._x.copy()


class RelaxModel:
    """RelaxPlant's dynamics as a batched one-step model at 0.02 s (exact for a held command)."""

    dt = 0.02

    def __init__(self, gain: float = 0.004, tau: float = 0.05) -> None:
        self.gain, self.tau = gain, tau

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        u = u.clamp(8, 400)
        target = self.gain * torch.stack([u[:, 0] - u[:, 1], u[:, 2] - u[:, 3]], -1)
        a = (1 - 1e-3 / self.tau) ** 20
        q = target + (x[:, 6:] - target) * a
        dq = (target - q) / self.tau
        return torch.cat([u, dq, q], -1)
