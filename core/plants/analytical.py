"""The analytical model as a plant: RK4 at 1 ms, exact state, no noise (its ground truth is its measurement)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from core.physics.model import JointKernel
from core.physics.params import JointParams
from core.plants.base import Plant, Sample
from core.progress import ProgressCallback
from core.state import DT_SIM, N_STATE, clamp_pressure, default_x0


@dataclass
class SimulatedRuns:
    """Batched open-loop runs on a uniform grid. x_meas, x_true: (R, N+1, 8); plant: the plant's description;
    extra: more metadata for the dataset (integrator, sensor statistics)."""

    x_meas: np.ndarray
    x_true: np.ndarray
    plant: dict[str, Any]
    extra: dict[str, Any] = field(default_factory=dict)


class AnalyticalPlantSpec(BaseModel):
    """The analytical model (physics.md) as a plant: RK4 at ``dt_sim``, exact state, no noise."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    plant: Literal["analytical"] = "analytical"
    params: JointParams = Field(default_factory=JointParams, description="The joint's parameters (SI)")
    dt_sim: float = Field(DT_SIM, gt=0, le=DT_SIM, description="RK4 step (s)")

    @model_validator(mode="before")
    @classmethod
    def _flat_params(cls, data: Any) -> Any:
        """JointParams fields may also be given flat: ``{"plant": "analytical", "mass": 1.2}``."""
        if isinstance(data, dict):
            flat = {k: v for k, v in data.items() if k in JointParams.model_fields}
            if flat:
                data = {k: v for k, v in data.items() if k not in flat}
                data["params"] = {**dict(data.get("params") or {}), **flat}
        return data

    def build(self) -> AnalyticalPlant:
        return AnalyticalPlant(self.params, dt=self.dt_sim, record=False)

    def for_output_step(self, dt: float) -> AnalyticalPlantSpec:
        """This spec with the largest RK4 step ≤ ``dt_sim`` that divides ``dt`` (s)."""
        n_sub = max(1, math.ceil(dt / self.dt_sim - 1e-9))
        return self.model_copy(update={"dt_sim": dt / n_sub})

    def simulate_runs(
        self, u: np.ndarray, dt: float, seeds: list[int], progress: ProgressCallback | None = None
    ) -> SimulatedRuns:
        """Hold ``u[:, k]`` (R, N+1, 4) kPa over each grid step ``dt`` from rest; the state is exact."""
        from core.physics.simulate import SEGMENT_S, WARMUP_S, simulate_segmented

        x0 = np.tile(default_x0(), (u.shape[0], 1))
        states = simulate_segmented(self.params, x0, u[:, :-1], dt, progress=progress)
        meta: dict[str, Any] = {"kind": "analytical", "params": self.params.model_dump(), "dt_sim": dt}
        extra = {"integrator": {"method": "rk4", "segment_s": SEGMENT_S, "warmup_s": WARMUP_S}}
        return SimulatedRuns(states, states, meta, extra)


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
