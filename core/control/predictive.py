"""Predictive sampling (Howell et al. 2022, MuJoCo MPC's baseline): perturb the nominal, keep the best.

Per :meth:`PredictiveSampling.step`, all on the model's device (one host copy: the 4 numbers applied):
1. warm start: the nominal knot sequence (K, 4) shifted forward by ``control_dt`` (the tail held);
2. candidates: the nominal itself and ``samples − 1`` Gaussian perturbations nominal + σ·z, z ~ N(0, I) per knot
   and input, clipped to the input bounds before the rollout;
3. roll all out, cost them (Eq. 7 + state-bound penalty, non-finite → +∞);
4. the lowest finite-cost candidate becomes the nominal, its first input is applied (none finite: the nominal
   stays and the last input is held).

Because the nominal is always among the candidates, the best cost is non-increasing for a fixed goal and state
(up to the warm-start shift): the method never does worse than holding its plan.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from pydantic import Field

from core.control.config import SamplingConfig
from core.control.sampling import OneStepModel, SamplingPlanner
from core.state import N_INPUT


class PredictiveSamplingConfig(SamplingConfig):
    """Settings of predictive sampling (the shared fields: :class:`~core.control.sampling.SamplingConfig`)."""

    planner: Literal["ps"] = Field("ps", description="The planner kind (the planner spec's key).")
    samples: int = Field(1500, ge=2, le=200_000, description="Candidates per step, the nominal included.")
    sigma: float = Field(40.0, ge=0, le=400, description="Std of the Gaussian perturbation per knot (kPa).")


class PredictiveSampling(SamplingPlanner):
    """Predictive sampling over a batched one-step model; ``nominal`` (K, 4) kPa is its whole state."""

    config: PredictiveSamplingConfig

    def __init__(
        self,
        model: OneStepModel,
        config: PredictiveSamplingConfig | None = None,
        device: str | torch.device | None = None,
    ) -> None:
        cfg = config or PredictiveSamplingConfig()
        super().__init__(model, cfg, device)
        self.nominal = torch.empty(cfg.knots, N_INPUT, device=self.device)
        self.reset()

    def reset(self, x0: np.ndarray | torch.Tensor | None = None) -> None:
        """Generator reseeded; the nominal holds x0's pressures (clipped; else u_min) over the horizon."""
        self._reset_common(x0)
        self.nominal = self.u_prev.expand(self.config.knots, N_INPUT).clone()

    def rollouts_per_step(self) -> int:
        """``samples`` (the nominal included)."""
        return self.config.samples

    @torch.no_grad()
    def step(self, x_meas: np.ndarray | torch.Tensor, x_goal: np.ndarray | torch.Tensor) -> np.ndarray:
        """One step; returns the input to apply now, (4,) kPa. x_meas: (8,); x_goal: (8,) or (T, 8)."""
        cfg = self.config
        x0, goal = self._inputs(x_meas, x_goal)
        if self.generation > 0:
            self.nominal = self.shift(self.nominal)
        z = torch.randn(cfg.samples - 1, cfg.knots, N_INPUT, generator=self.generator, device=self.device)
        cand = self._clip(torch.cat([self.nominal[None], self.nominal + cfg.sigma * z]))
        u_seq, x, cost = self._evaluate(x0, goal, cand, self._past_or_none(x0))
        order = torch.argsort(cost)  # +inf (incl. former NaN) sorts last
        best = order[0]
        finite = torch.isfinite(cost[best])
        self.nominal = torch.where(finite, cand[best], self.nominal)
        u_now = torch.where(finite, u_seq[best, 0], self.u_prev)
        self._keep(x, u_seq, cost, order, best)
        return self._apply(u_now)  # the one host copy per step
