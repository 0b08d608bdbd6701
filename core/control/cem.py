"""CEM in its improved form iCEM (Pinneri et al. 2020): a Gaussian over knot sequences, refit to elites.

State across steps: the mean μ (K, 4) kPa and the kept elites. Per :meth:`CEM.step`, all on the model's device
(one host copy per step: the 4 numbers applied):
1. warm start: μ and the kept elites shifted forward by ``control_dt`` (the tail held); σ reset to ``sigma``;
2. for each of ``iterations`` inner iterations i: n_i = max(2·elites, round(samples · shrink^−i)) fresh samples
   μ + σ ⊙ coloured noise (power spectrum 1/f^β along the knots, unit variance per knot), clipped to the input
   bounds before the rollout; plus the ``keep_fraction`` best elites of the previous iteration (of the previous
   step at i = 0; right after a reset, copies of μ); at the last iteration the mean μ itself replaces one sample;
3. roll out, cost (Eq. 7 + state-bound penalty, non-finite → +∞), take the ``elites`` lowest-cost samples and
   refit with momentum α: μ ← α μ + (1 − α) mean(elites), σ ← α σ + (1 − α) std(elites) (finite elites only);
4. apply the first input of the best sample seen over all iterations of this step (none finite: hold).

Every iteration is one batched rollout (the iterations depend on each other; members never loop).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from pydantic import Field

from core.control.config import SamplingConfig
from core.control.sampling import OneStepModel, SamplingPlanner, colored_noise
from core.state import N_INPUT


class CEMConfig(SamplingConfig):
    """Settings of iCEM (the shared fields: :class:`~core.control.sampling.SamplingConfig`)."""

    planner: Literal["cem"] = Field("cem", description="The planner kind (the planner spec's key).")
    samples: int = Field(600, ge=4, le=200_000, description="Fresh samples at the first inner iteration.")
    iterations: int = Field(3, ge=1, le=20, description="Inner iterations (refits) per control step.")
    elite_fraction: float = Field(
        0.1, gt=0, le=0.5, description="Elites refitting the Gaussian (fraction of samples, at least 2)."
    )
    sigma: float = Field(
        50.0, ge=0, le=400, description="Initial std of the Gaussian per knot (kPa), each step."
    )
    beta: float = Field(2.0, ge=0, le=6, description="Coloured-noise exponent: spectrum 1/f^β (0 = white).")
    shrink: float = Field(1.25, ge=1, le=10, description="γ: the sample count shrinks by γ per iteration.")
    keep_fraction: float = Field(
        0.3, ge=0, le=1, description="Fraction of the elites carried to the next iteration and the next step."
    )
    momentum: float = Field(0.1, ge=0, lt=1, description="α: weight of the old mean and std in the refit.")

    def counts(self) -> tuple[list[int], int, int]:
        """(fresh samples per iteration, elites, kept elites); each iteration rolls out fresh + kept."""
        n_elite = max(2, round(self.elite_fraction * self.samples))
        fresh = [max(2 * n_elite, round(self.samples * self.shrink**-i)) for i in range(self.iterations)]
        return fresh, n_elite, round(self.keep_fraction * n_elite)


class CEM(SamplingPlanner):
    """iCEM over a batched one-step model; ``nominal`` (the mean μ, (K, 4) kPa) and ``kept`` (E_k, K, 4)."""

    config: CEMConfig

    def __init__(
        self, model: OneStepModel, config: CEMConfig | None = None, device: str | torch.device | None = None
    ) -> None:
        cfg = config or CEMConfig()
        super().__init__(model, cfg, device)
        self.fresh, self.n_elite, self.n_keep = cfg.counts()
        self.nominal = torch.empty(cfg.knots, N_INPUT, device=self.device)
        self.kept = torch.empty(self.n_keep, cfg.knots, N_INPUT, device=self.device)
        self.reset()

    def reset(self, x0: np.ndarray | torch.Tensor | None = None) -> None:
        """Generator reseeded; μ holds x0's pressures (clipped; else u_min); the kept elites are copies of μ."""
        self._reset_common(x0)
        self.nominal = self.u_prev.expand(self.config.knots, N_INPUT).clone()
        self.kept = self.nominal.expand(self.n_keep, *self.nominal.shape).clone()

    def rollouts_per_step(self) -> int:
        """Σ_i (n_i + kept): the fresh samples of every inner iteration and the kept elites they carry."""
        return sum(self.fresh) + self.config.iterations * self.n_keep

    @torch.no_grad()
    def step(self, x_meas: np.ndarray | torch.Tensor, x_goal: np.ndarray | torch.Tensor) -> np.ndarray:
        """One step of ``iterations`` refits; returns the input to apply now, (4,) kPa. x_meas: (8,);
        x_goal: (8,) or (T, 8)."""
        cfg = self.config
        dev = self.device
        x0, goal = self._inputs(x_meas, x_goal)
        past = self._past_or_none(x0)
        if self.generation > 0:
            self.nominal = self.shift(self.nominal)
            self.kept = self.shift(self.kept)
        mu = self.nominal
        std = torch.full_like(mu, cfg.sigma)
        a = cfg.momentum
        best_cost = torch.tensor(float("inf"), device=dev)
        best_u = self.u_prev.expand(cfg.horizon, N_INPUT)
        best_x = torch.full((cfg.horizon + 1, x0.numel()), float("nan"), device=dev)
        for i, n in enumerate(self.fresh):  # inner iterations (≤ 20), each one batched rollout
            z = colored_noise(self.generator, (n, cfg.knots, N_INPUT), dev, cfg.beta)
            fresh = mu + std * z
            if i == cfg.iterations - 1:
                fresh[-1] = mu
            cand = self._clip(torch.cat([fresh, self.kept]))
            u_seq, x, cost = self._evaluate(x0, goal, cand, past)
            order = torch.argsort(cost)  # +inf (incl. former NaN) sorts last
            top = order[0]
            better = cost[top] < best_cost
            best_cost = torch.where(better, cost[top], best_cost)
            best_u = torch.where(better, u_seq[top], best_u)
            best_x = torch.where(better, x[top], best_x)
            elites = cand[order[: self.n_elite]]
            ok = torch.isfinite(cost[order[: self.n_elite]]).float()[:, None, None]
            cnt = ok.sum().clamp_min(1.0)
            e_mu = (elites * ok).sum(0) / cnt
            e_std = (((elites - e_mu) ** 2 * ok).sum(0) / cnt).sqrt()
            any_ok = ok.sum() > 0
            mu = torch.where(any_ok, a * mu + (1 - a) * e_mu, mu)
            std = torch.where(any_ok, a * std + (1 - a) * e_std, std)
            self.kept = elites[: self.n_keep]
        finite = torch.isfinite(best_cost)
        self.nominal = self._clip(mu)
        u_now = torch.where(finite, best_u[0], self.u_prev)
        self._keep(x, u_seq, cost, order, order[0])
        self._plan_x, self._plan_u, self._plan_cost = (
            best_x,
            best_u,
            best_cost,
        )  # the best over all iterations
        return self._apply(u_now)  # the one host copy per step
