"""A learned one-step model as a plant, at the model's own step (0.02 s), with the rig's sensing optionally on top.

Any module with ``.dt`` and batched ``.step(x: (B, 8), u: (B, 4)) -> (B, 8)`` serves: our bundles
(``core.learning.bundle.load_bundle``) and the paper's published networks (``core.learning.dlmpc.load_dlmpc``;
N_sim + N_err is the best public model of the paper's real robot). The state is projected after every step
(pressures to 0–450 kPa, angles to ±2 rad), because free-running networks can leave the data's range.

A state-history model (``model.history`` = k > 1) gets the plant's own k − 1 previous (projected) states at the
model's dt, oldest first; after :meth:`LearnedPlant.reset` they are the start state repeated (at rest).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from core.learning.loader import ModelRef, PaperModelRef, load_model
from core.plants.base import Plant, Sample
from core.plants.registry import PlantContext, register_plant
from core.state import N_STATE, clamp_pressure, default_x0

P_PROJECT = (0.0, 450.0)
Q_PROJECT = 2.0


class LearnedPlant(Plant):
    """``model`` as a plant. ``sensing``: add sensor noise like the rig's L5 (angles ``angle_noise_rad``,
    velocities ``velocity_noise``, pressures noise + 1 kPa quantisation) to what :meth:`measure` reports;
    the noise-free model state stays on the ground-truth channel."""

    kind = "learned"

    def __init__(
        self,
        model: Any,
        *,
        sensing: bool = False,
        seed: int = 0,
        angle_noise_rad: float = 0.005,
        velocity_noise: float = 0.3,
        pressure_noise_kpa: float = 0.5,
        source: dict[str, Any] | None = None,
    ) -> None:
        self.model = model
        self.dt = float(model.dt)
        self.sensing = sensing
        self.noise = (float(angle_noise_rad), float(velocity_noise), float(pressure_noise_kpa))
        self.source = source or {}
        param = next(iter(model.parameters()), None) if hasattr(model, "parameters") else None
        self._dtype = param.dtype if param is not None else torch.float32
        self._device = param.device if param is not None else torch.device("cpu")
        self.seed = int(seed)
        #: k of a state-history model (1: one state); the plant keeps the k − 1 states before the current one.
        self.history = int(getattr(model, "history", 1))
        self.reset()

    @property
    def t(self) -> float:
        return self._n * self.dt

    def reset(self, x0: np.ndarray | None = None, *, seed: int | None = None) -> Sample:
        if seed is not None:
            self.seed = int(seed)
        self._rng = np.random.default_rng(self.seed)
        x = default_x0() if x0 is None else np.array(x0, dtype=np.float64).reshape(-1)
        if x.shape != (N_STATE,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x0: expected 8 finite numbers, got shape {x.shape}")
        self._x = x
        self._past = np.repeat(x[None], self.history - 1, axis=0)  # (k−1, 8), oldest first
        self._u = clamp_pressure(x[:4].copy())
        self._n = 0
        self._last = self._sense()
        self._samples = [self._last]
        return self._last

    def _sense(self) -> Sample:
        x = self._x.copy()
        if self.sensing:
            a, v, p = self.noise
            x[6:8] += self._rng.normal(0, a, 2)
            x[4:6] += self._rng.normal(0, v, 2)
            x[0:4] = np.round(x[0:4] + self._rng.normal(0, p, 4))
        return Sample(self.t, x, self._u.copy())

    def step(self, u: np.ndarray, duration: float) -> Sample:
        u = clamp_pressure(np.asarray(u, dtype=np.float64).reshape(4))
        self._u = u
        n = max(0, round(duration / self.dt))
        xt = torch.as_tensor(self._x[None], dtype=self._dtype, device=self._device)
        ut = torch.as_tensor(u[None], dtype=self._dtype, device=self._device)
        past = None
        if self.history > 1:
            past = torch.as_tensor(self._past[None], dtype=self._dtype, device=self._device)
        with torch.no_grad():
            for _ in range(n):
                if past is None:
                    xt = self.model.step(xt, ut)
                else:
                    nxt = self.model.step(xt, ut, past)
                    past = torch.cat([past[:, 1:], xt[:, None]], 1)
                    self._past = past[0].double().cpu().numpy()
                    xt = nxt
                xt[:, 0:4] = xt[:, 0:4].clamp(*P_PROJECT)
                xt[:, 6:8] = xt[:, 6:8].clamp(-Q_PROJECT, Q_PROJECT)
                self._n += 1
                self._x = xt[0].double().cpu().numpy()
                self._last = self._sense()
                self._samples.append(self._last)
        return self._last

    def measure(self) -> Sample:
        return self._last

    def drain_samples(self) -> list[Sample]:
        out, self._samples = self._samples, []
        return out

    def ground_truth(self) -> np.ndarray:
        return self._x.copy()

    def describe(self) -> dict[str, object]:
        return {"kind": self.kind, "dt": self.dt, "sensing": self.sensing, "seed": self.seed, **self.source}


class LearnedPlantSpec(BaseModel):
    """A learned one-step model as a plant (default: the paper's real-robot networks N_sim + N_err)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    plant: Literal["learned"] = "learned"
    model: ModelRef = Field(default_factory=PaperModelRef, description="The model the plant steps")
    sensing: bool = Field(False, description="Add the rig's sensor noise to what the plant reports")


def build_learned_plant(spec: LearnedPlantSpec, context: PlantContext) -> LearnedPlant:
    model = load_model(spec.model, resolve_record=context.resolve_record, paper_dir=context.paper_dir)
    return LearnedPlant(model, sensing=spec.sensing, source={"model": spec.model.model_dump(mode="json")})


register_plant("learned", LearnedPlantSpec, build_learned_plant)
