"""RigPlant: one rig instance behind the Plant interface (sensor samples out, true state on its own channel)."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from core.plants.analytical import SimulatedRuns
from core.plants.base import Plant, Sample
from core.plants.rig.config import RigConfig, resolve
from core.plants.rig.sim import RigSim, simulate_rig_runs
from core.progress import ProgressCallback, sub_callback
from core.state import N_STATE, clamp_pressure, default_x0


class RigPlant(Plant):
    """The virtual rig. ``seed`` seeds the sensor noise and timing (reseeded by ``reset(seed=...)``)."""

    kind = "rig"

    def __init__(self, config: RigConfig | None = None, *, seed: int = 0) -> None:
        self.config = config if config is not None else RigConfig()
        self.params = resolve(self.config)
        self.dt = float(self.config.dt_sim)
        self.seed = int(seed)
        self._sim = RigSim(self.params, [self.seed])
        self._samples: list[Sample] = []
        self._last: Sample | None = None
        self._u = clamp_pressure(default_x0()[:4])
        self.reset()

    @property
    def t(self) -> float:
        return self._sim.t

    def reset(self, x0: np.ndarray | None = None, *, seed: int | None = None) -> Sample:
        if seed is not None:
            self.seed = int(seed)
            self._sim = RigSim(self.params, [self.seed])
        x = default_x0() if x0 is None else np.array(x0, dtype=np.float64).reshape(-1)
        if x.shape != (N_STATE,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x0: expected 8 finite numbers, got shape {x.shape}")
        self._sim.reset(x[None])
        self._u = clamp_pressure(x[:4].copy())
        ts, xs = self._sim.sensors[0].sample(np.zeros(1), x[None])
        self._samples = [Sample(float(a), b, self._u.copy()) for a, b in zip(ts, xs, strict=True)]
        self._last = self._samples[-1]
        return self._last

    def step(self, u: np.ndarray, duration: float) -> Sample:
        u = clamp_pressure(np.asarray(u, dtype=np.float64).reshape(4))
        self._u = u
        n = max(0, round(duration / self.dt))
        if n == 0:
            return self.measure()
        t0 = self._sim.t
        seg = self._sim.advance(np.broadcast_to(u, (1, n, 4)))
        tg = t0 + self.dt * np.arange(n + 1)
        ts, xs = self._sim.sensors[0].sample(tg, seg[0])
        new = [Sample(float(a), b, u.copy()) for a, b in zip(ts, xs, strict=True)]
        self._samples.extend(new)
        if new:
            self._last = new[-1]
        return self.measure()

    def measure(self) -> Sample:
        assert self._last is not None
        return self._last

    def drain_samples(self) -> list[Sample]:
        out, self._samples = self._samples, []
        return out

    def ground_truth(self) -> np.ndarray:
        return self._sim.x[0, :8].copy()

    def hidden_state(self) -> dict[str, Any]:
        """The rig's internal states beyond the joint state (evaluation and tests only)."""
        x = self._sim.x[0]
        return {
            "bouc_wen": x[8:10].copy(),
            "maxwell": x[10:14].reshape(2, 2).copy(),
            "supply_kpa": float(x[14]),
        }

    def describe(self) -> dict[str, object]:
        return {**self.params.describe(), "dt": self.dt, "seed": self.seed}


class RigPlantSpec(RigConfig):
    """The virtual rig as a plant: :class:`RigConfig`'s fields (an instance, layer switches, overrides) with
    ``plant = "rig"``. The plant's seed (sensor noise and timing) is the experiment's or the run's seed."""

    plant: Literal["rig"] = "rig"

    def config(self) -> RigConfig:
        """The :class:`RigConfig` part."""
        return RigConfig.model_validate(self.model_dump(exclude={"plant"}))

    def build(self) -> RigPlant:
        return RigPlant(self.config())

    def simulate_runs(
        self, u: np.ndarray, dt: float, seeds: list[int], progress: ProgressCallback | None = None
    ) -> SimulatedRuns:
        """Batched rig runs of ``u`` (R, N+1, 4) kPa, one seed per run; sensor samples resampled to ``dt``."""
        sim = simulate_rig_runs(self.config(), u, dt, seeds, progress=sub_callback(progress, 0.0, 0.98))
        return SimulatedRuns(sim.x_meas, sim.x_true, sim.describe, {"sensor": sim.sensor_stats})
