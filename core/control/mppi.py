"""MPPI (Williams et al. 2017, information-theoretic MPC), in pytorch_mppi's formulation, over knots.

The nominal knot sequence U (K, 4) kPa; per :meth:`MPPI.step`, all on the model's device (one host copy):
1. warm start: U shifted forward by ``control_dt`` (the tail holds the last knot; pytorch_mppi rolls by one step
   and fills the tail with ``u_init``: the same when ``control_dt == dt`` up to that tail);
2. ε ~ N(0, σ² I) per knot and input (``noise_smoothing`` α > 0: an AR(1) filter along the knots, so the sampled
   sequences are smooth, SMPPI-like; the variance per knot stays σ²);
3. v = clip(U + ε) to the input bounds *before* the rollout, and ε ← v − U (pytorch_mppi's bounded noise);
4. S = J(v) (Eq. 7 + state-bound penalty, non-finite → +∞), plus with ``control_cost`` pytorch_mppi's / Williams'
   λ Σ_k U_kᵀ Σ⁻¹ ε_k (off by default: with absolute pressures as inputs it pulls U toward 0 kPa);
5. w = exp(−(S − min S)/λ) / Σ exp(…) (a +∞ cost weighs exactly 0; with ``ess_target`` λ is chosen each step
   from a log grid relative to the spread of S so that 1/Σw² is nearest ``ess_target``·N); U ← U + Σᵢ wᵢ εᵢ — a convex combination of
   clipped samples, so U never leaves the bounds; the first input of U is applied.
If no sample is finite, U stays and the last input is held. ``last_plan`` / ``last_cost`` are the lowest-cost
sample's (the weighted mean that is applied is not rolled out again).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import torch
from pydantic import Field, model_validator

from core.control.config import SamplingConfig
from core.control.sampling import OneStepModel, SamplingPlanner, gaussian
from core.state import N_INPUT


class MPPIConfig(SamplingConfig):
    """Settings of MPPI (the shared fields: :class:`~core.control.sampling.SamplingConfig`)."""

    planner: Literal["mppi"] = Field("mppi", description="The planner kind (the planner spec's key).")
    samples: int = Field(
        1500, ge=2, le=200_000, description="Sampled sequences per step (K in pytorch_mppi)."
    )
    sigma: float = Field(40.0, ge=0, le=400, description="Noise std per knot and input (kPa): Σ = σ²·I.")
    temperature: float = Field(
        1.0, gt=0, le=1e9, description="λ: the cost scale of the exponential weighting (smaller = greedier)."
    )
    noise_smoothing: float = Field(
        0.0, ge=0, lt=1, description="AR(1) coefficient of the noise along the knots (0 = white; SMPPI-like)."
    )
    control_cost: bool = Field(
        False, description="Add the original λ·Uᵀ Σ⁻¹ ε control cost to each sample's cost (pytorch_mppi's)."
    )
    ess_target: float | None = Field(
        None,
        gt=0,
        le=1,
        description="Adapt λ each step so that the effective sample size 1/Σw² is near this fraction of the "
        "samples (None: the fixed temperature).",
    )

    @model_validator(mode="after")
    def _check_mppi(self) -> MPPIConfig:
        if self.control_cost and self.sigma <= 0:
            raise ValueError("sigma: must be > 0 with control_cost")
        if self.control_cost and self.ess_target is not None:
            raise ValueError("ess_target: not with control_cost (its term scales with λ)")
        return self


class MPPI(SamplingPlanner):
    """MPPI over a batched one-step model; ``nominal`` (K, 4) kPa is its state across steps."""

    config: MPPIConfig

    def __init__(
        self, model: OneStepModel, config: MPPIConfig | None = None, device: str | torch.device | None = None
    ) -> None:
        cfg = config or MPPIConfig()
        super().__init__(model, cfg, device)
        self.nominal = torch.empty(cfg.knots, N_INPUT, device=self.device)
        #: (N,) the weights of the last step's samples (for inspection and the effective sample size).
        self.weights: torch.Tensor | None = None
        #: λ used at the last step (``ess_target``: adapted; a 0-d tensor then).
        self.temperature: float | torch.Tensor = cfg.temperature
        #: λ candidates relative to the cost spread (``ess_target``): 10^-3 … 10^3, 61 points (10^0.1 apart).
        self._lam_grid = torch.logspace(-3, 3, 61, device=self.device)
        self.reset()

    def reset(self, x0: np.ndarray | torch.Tensor | None = None) -> None:
        """Generator reseeded; the nominal holds x0's pressures (clipped; else u_min) over the horizon."""
        self._reset_common(x0)
        self.nominal = self.u_prev.expand(self.config.knots, N_INPUT).clone()
        self.weights = None

    def rollouts_per_step(self) -> int:
        """``samples``."""
        return self.config.samples

    def _temperature(self, shifted: torch.Tensor, finite: torch.Tensor, target: float) -> torch.Tensor:
        """λ from a log grid (relative to the spread of the finite costs) whose effective sample size is
        nearest ``ess_target``·N; one batched evaluation of every grid point, no host copy. Returns a 0-d tensor."""
        s = torch.where(finite, shifted, 0.0)
        n_fin = finite.sum().clamp_min(1)
        spread = (s.sum() / n_fin).clamp_min(1e-12)  # mean excess over the best cost
        grid = spread * self._lam_grid  # (G,)
        w = torch.exp(-shifted[None] / grid[:, None])  # (G, N)
        w = w / w.sum(1, keepdim=True).clamp_min(1e-30)
        ess = 1.0 / (w * w).sum(1).clamp_min(1e-30)
        pick = torch.argmin((ess - target * self.config.samples).abs())
        return grid[pick]

    @property
    def effective_samples(self) -> float:
        """1 / Σ wᵢ² of the last step (nan before the first): how many samples the update really averaged."""
        return float("nan") if self.weights is None else float(1.0 / (self.weights**2).sum())

    @torch.no_grad()
    def step(self, x_meas: np.ndarray | torch.Tensor, x_goal: np.ndarray | torch.Tensor) -> np.ndarray:
        """One step; returns the input to apply now, (4,) kPa. x_meas: (8,); x_goal: (8,) or (T, 8)."""
        cfg = self.config
        x0, goal = self._inputs(x_meas, x_goal)
        if self.generation > 0:
            self.nominal = self.shift(self.nominal)
        shape = (cfg.samples, cfg.knots, N_INPUT)
        eps = cfg.sigma * gaussian(self.generator, shape, self.device, cfg.noise_smoothing)
        cand = self._clip(self.nominal + eps)
        eps = cand - self.nominal
        u_seq, x, cost = self._evaluate(x0, goal, cand, self._past_or_none(x0))
        if cfg.control_cost:
            lam_inv_sigma = cfg.temperature / cfg.sigma**2
            cost = cost + lam_inv_sigma * (self.nominal * eps).sum(dim=(1, 2))
        finite = torch.isfinite(cost)
        order = torch.argsort(cost)  # +inf (incl. former NaN) sorts last
        best = order[0]
        beta = cost[best]
        any_finite = torch.isfinite(beta)
        shifted = torch.where(finite, cost - torch.where(any_finite, beta, 0.0), float("inf"))
        target = cfg.ess_target
        lam = cfg.temperature if target is None else self._temperature(shifted, finite, target)
        self.temperature = lam
        w = torch.exp(-shifted / lam)  # exp(−inf) = 0 exactly
        w = w / w.sum().clamp_min(1e-30)  # ≥ 1 (the best sample's weight is exp(0)) when any is finite
        updated = self.nominal + torch.einsum("n,nkc->kc", w, eps)
        self.nominal = torch.where(any_finite, self._clip(updated), self.nominal)
        self.weights = w
        u_now = torch.where(any_finite, self.w_interp[0] @ self.nominal, self.u_prev)
        self._keep(x, u_seq, cost, order, best)
        return self._apply(u_now)  # the one host copy per step


class ReferenceMPPI:
    """pytorch_mppi's ``MPPI`` (a dev dependency) on the same model, cost, bounds, budget and warm start as
    :class:`MPPI`: the external reference for ours (the test compares them; ``softmpc bench planner`` times it).

    The model is rolled out through the same inference path (``MPPI(...).rollout_model``); the cost (Eq. 7 + the
    state-bound penalty) is given to pytorch_mppi as its terminal cost over the whole predicted trajectory (its
    running cost is 0); without ``control_cost`` its λ·Uᵀ Σ⁻¹ ε term is dropped (control-cost weight 0). Its
    nominal is shifted by our warm start (``control_dt``, tail held) instead of its roll-and-fill. Needs
    ``knots == horizon`` (pytorch_mppi samples free sequences) and a one-step model without state history.
    pytorch_mppi draws from torch's global generator: :meth:`reset` seeds it with ``config.seed``.
    """

    def __init__(
        self, model: OneStepModel, config: MPPIConfig | None = None, device: str | torch.device | None = None
    ) -> None:
        cfg = config or MPPIConfig()
        if cfg.knots != cfg.horizon:
            raise ValueError("knots: pytorch_mppi samples free sequences; set knots = horizon")
        self.config = cfg
        self.frame = MPPI(model, cfg, device)  # our weights, bounds, cost and rollout path
        if self.frame.history > 1:
            raise ValueError("model: pytorch_mppi's dynamics take no state history")
        self.device = self.frame.device
        self._x0 = torch.zeros(8, device=self.device)
        self._goal = torch.zeros(cfg.horizon, 8, device=self.device)
        self.ctrl: Any = None
        self.generation = 0
        self.reset()

    def _terminal(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Our cost of each sample: states (1, N, T, 8) = x_1..x_T, actions (1, N, T, 4) → (N,)."""
        n = states.shape[1]
        xs = torch.cat([self._x0.expand(n, 1, -1), states[0]], 1)
        return self.frame._cost(xs, actions[0], self._goal)

    def reset(self, x0: np.ndarray | torch.Tensor | None = None) -> None:
        """torch's global generator seeded with ``config.seed``; the nominal holds x0's pressures."""
        import pytorch_mppi

        cfg = self.config
        torch.manual_seed(cfg.seed)
        self.frame.reset(x0)
        dev = self.device
        step = self.frame.rollout_model.step
        self.ctrl = pytorch_mppi.MPPI(
            lambda s, a: step(s, a),
            lambda s, a: torch.zeros(s.shape[0], device=dev),
            8,
            torch.eye(N_INPUT, device=dev) * cfg.sigma**2,
            num_samples=cfg.samples,
            horizon=cfg.horizon,
            device=dev,
            lambda_=cfg.temperature,
            u_min=torch.full((N_INPUT,), cfg.u_min, device=dev),
            u_max=torch.full((N_INPUT,), cfg.u_max, device=dev),
            U_init=self.frame.u_prev.expand(cfg.horizon, N_INPUT).clone(),
            terminal_state_cost=self._terminal,
        )
        if not cfg.control_cost:
            self.ctrl._compute_action_cost = torch.zeros_like
        self.generation = 0

    @torch.no_grad()
    def step(self, x_meas: np.ndarray | torch.Tensor, x_goal: np.ndarray | torch.Tensor) -> np.ndarray:
        """One pytorch_mppi command; returns the input to apply now, (4,) kPa."""
        self._x0, self._goal = self.frame._inputs(x_meas, x_goal)
        if self.generation > 0:
            self.ctrl.U = self.frame.shift(self.ctrl.U)
        u = self.ctrl.command(self._x0, shift_nominal_trajectory=False).reshape(N_INPUT)
        self.frame.u_prev = u
        self.generation += 1
        return u.cpu().numpy().astype(np.float64)
