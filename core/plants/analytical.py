"""The analytical model as a plant: RK4 at 1 ms, exact state, no noise (its ground truth is its measurement)."""

from __future__ import annotations

import numpy as np

from core.physics.model import JointKernel
from core.physics.params import JointParams
from core.plants.base import Plant, Sample
from core.state import DT_SIM, N_STATE, clamp_pressure, default_x0


def _check_x0(x0: np.ndarray | None) -> np.ndarray:
    x = default_x0() if x0 is None else np.array(x0, dtype=np.float64).reshape(-1)
    if x.shape != (N_STATE,) or not np.all(np.isfinite(x)):
        raise ValueError(f"x0: expected 8 finite numbers, got shape {x.shape}")
    return x


class AnalyticalPlant(Plant):
    """Eq. 4 integrated with RK4 at ``dt`` (1 ms); commands clamped to 8–400 kPa and held.

    ``record``: keep every internal step as a sample for :meth:`drain_samples` (1 kHz); otherwise only the last.
    """

    kind = "analytical"

    def __init__(self, params: JointParams | None = None, *, dt: float = DT_SIM, record: bool = True) -> None:
        self.params = params if params is not None else JointParams()
        self.dt = float(dt)
        self.record = record
        self._kernel = JointKernel(self.params)
        self._x = default_x0()
        self._u = clamp_pressure(self._x[:4].copy())
        self._n = 0
        self._samples: list[Sample] = []
        self.reset()

    @property
    def t(self) -> float:
        return self._n * self.dt

    def reset(self, x0: np.ndarray | None = None, *, seed: int | None = None) -> Sample:
        """Reset to ``x0`` (8,) at t = 0. ``seed`` is accepted for the interface (this plant draws nothing)."""
        self._x = _check_x0(x0)
        self._u = clamp_pressure(self._x[:4].copy())
        self._n = 0
        s = self.measure()
        self._samples = [s]
        return s

    def step(self, u: np.ndarray, duration: float) -> Sample:
        """Hold ``u`` (4,) kPa for ``duration`` s (rounded to whole steps of ``dt``)."""
        u = clamp_pressure(np.asarray(u, dtype=np.float64).reshape(4))
        self._u = u
        n = max(0, round(duration / self.dt))
        x = self._x
        for _ in range(n):
            x = self._kernel.rk4_step(x, u, self.dt)
            self._n += 1
            if self.record:
                self._samples.append(Sample(self.t, x.copy(), u.copy()))
        self._x = x
        if not self.record and n:
            self._samples.append(self.measure())
        return self.measure()

    def measure(self) -> Sample:
        return Sample(self.t, self._x.copy(), self._u.copy())

    def drain_samples(self) -> list[Sample]:
        out, self._samples = self._samples, []
        return out

    def ground_truth(self) -> np.ndarray:
        return self._x.copy()

    def describe(self) -> dict[str, object]:
        return {"kind": self.kind, "dt": self.dt, "params": self.params.model_dump()}
