"""NEMPC: one generation of a genetic algorithm per control step, over any batched one-step model.

The whole generation (rollout, cost, selection, crossover, mutation, strangers) runs on the model's tensor
device; the only device-to-host copy per step is the applied input (4 numbers). Inputs are parameterised by
``K`` knots per sequence (population tensor (P, K, 4), kPa), interpolated convexly onto the T model steps.

Per :meth:`NEMPC.step`:
1. warm start: the population bred at the previous step, shifted forward by ``control_dt`` (interpolated);
2. roll all P sequences out through the model from the measured state; cost Eq. 7 (+ state-bound penalty);
3. apply the first input of the lowest finite-cost member (NaN/inf never win; if none is finite, hold);
4. breed the next population: elites (best by cost), children by uniform crossover of two distinct elites
   (per gene), each child mutated with probability ``p_mutate`` by U(−σ, σ) per gene, fresh uniform strangers,
   and one member holding the applied input; all clipped to the input bounds.

A state-history model (``model.history`` = k > 1, beyond the paper) also takes the k − 1 states before the
current one at the model's dt, oldest first: NEMPC keeps the last (k − 1)·(dt / control_dt) + 1 measured states
(the measurements every (dt / control_dt)-th apart; right after :meth:`NEMPC.reset` the first measurement stands
for the missing ones) and passes that window to every member's rollout, shifting the predictions into it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

from core.control.config import NEMPCConfig
from core.control.cost import trajectory_cost
from core.control.knots import interp_matrix, knot_positions
from core.state import ANGLES, N_INPUT, N_STATE, PRESSURES, VELOCITIES

#: How many next-best members' predicted paths a step keeps for :meth:`NEMPC.elite_angles` (for the live view).
MAX_ELITE_PATHS = 8


class StepModel(Protocol):
    """Any batched one-step model: ``step(x: (B, 8), u: (B, 4)) -> (B, 8)`` after ``dt`` seconds."""

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor: ...


@dataclass(frozen=True)
class Plan:
    """The best member's predicted horizon at the last step.

    x: (T+1, 8) predicted states (x[0] = the measured state); u: (T, 4) inputs (kPa); cost: its cost;
    t: (T+1,) times ahead (s).
    """

    x: np.ndarray
    u: np.ndarray
    cost: float
    t: np.ndarray

    @property
    def angles(self) -> np.ndarray:
        """(T+1, 2) predicted (u, v) in rad."""
        return self.x[:, ANGLES]


def _model_device(model: object) -> torch.device | None:
    params = getattr(model, "parameters", None)
    if callable(params):
        for p in params():
            return p.device
    return None


class NEMPC:
    """Non-linear evolutionary MPC (the paper, section 3.1).

    model: a batched one-step model with ``step(x, u)`` (surrogate, combined, analytical, hybrid);
    config: :class:`NEMPCConfig`; device: where the population lives (default: the model's device, else cpu).
    """

    def __init__(
        self, model: StepModel, config: NEMPCConfig | None = None, device: str | torch.device | None = None
    ) -> None:
        self.model = model
        self.config = cfg = config or NEMPCConfig()
        #: What the rollouts call: the fused inference path where it applies (``config.fuse``, see
        #: :mod:`core.learning.fused`: exact up to float rounding), else the model itself.
        self.rollout_model: StepModel = model
        if cfg.fuse:
            from core.learning.fused import fuse_for_inference

            self.rollout_model = fuse_for_inference(model) or model
        model_dt = getattr(model, "dt", None)
        if model_dt is not None and abs(float(model_dt) - cfg.dt) > 1e-9:
            raise ValueError(f"dt: config {cfg.dt} s differs from the model's {model_dt} s")
        self.device = (
            torch.device(device) if device is not None else (_model_device(model) or torch.device("cpu"))
        )
        #: k of a state-history model (1: the paper's models); its past measurements are every stride-th.
        self.history = int(getattr(model, "history", 1))
        self._hist_stride = max(1, round(cfg.dt / cfg.control_dt))
        if self.history > 1 and abs(self._hist_stride * cfg.control_dt - cfg.dt) > 1e-9:
            raise ValueError(
                f"control_dt: a state-history model needs dt ({cfg.dt} s) to be a whole multiple of it"
            )
        self._meas: torch.Tensor | None = None
        dev, f32 = self.device, torch.float32
        self.n_elite, self.n_child, self.n_stranger = cfg.counts()
        steps = torch.arange(cfg.horizon, dtype=torch.float64)
        #: (T, K) knots → inputs; (K, K) shift by one control period for the warm start.
        self.w_interp = interp_matrix(steps, cfg.knots, cfg.horizon).to(dev, f32)
        shift = knot_positions(cfg.knots, cfg.horizon) + cfg.control_dt / cfg.dt
        self.w_shift = interp_matrix(shift, cfg.knots, cfg.horizon).to(dev, f32)
        self.q = torch.tensor(cfg.q, device=dev, dtype=f32)
        self.q_final = torch.tensor(cfg.q_final_diag, device=dev, dtype=f32)
        self.r = torch.tensor(cfg.r, device=dev, dtype=f32)
        inf = float("inf")
        lo = [-inf] * N_STATE
        hi = [inf] * N_STATE
        for i in range(VELOCITIES.start, VELOCITIES.stop):
            lo[i], hi[i] = -cfg.velocity_limit, cfg.velocity_limit
        for i in range(ANGLES.start, ANGLES.stop):
            lo[i], hi[i] = -cfg.angle_limit, cfg.angle_limit
        self.x_lo = torch.tensor(lo, device=dev, dtype=f32)
        self.x_hi = torch.tensor(hi, device=dev, dtype=f32)
        self.generator = torch.Generator(device=dev)
        self.population = torch.empty(cfg.population, cfg.knots, N_INPUT, device=dev, dtype=f32)
        self.u_prev = torch.empty(N_INPUT, device=dev, dtype=f32)
        self.generation = 0
        self._plan_x: torch.Tensor | None = None
        self._plan_u: torch.Tensor | None = None
        self._plan_cost: torch.Tensor | None = None
        self._last_costs: torch.Tensor | None = None
        self._elites_q: tuple[torch.Tensor, torch.Tensor] | None = None
        self.reset()

    # ------------------------------------------------------------------ public API
    def reset(self, x0: np.ndarray | torch.Tensor | None = None) -> None:
        """Fresh uniform population, generator reseeded; the 'last applied input' becomes x0's pressures."""
        cfg = self.config
        self.generator.manual_seed(cfg.seed)
        self.population = self._uniform(cfg.population)
        if x0 is not None:
            p = torch.as_tensor(np.asarray(x0, dtype=np.float32)[PRESSURES], device=self.device)
            self.u_prev = p.clamp(cfg.u_min, cfg.u_max)
        else:
            self.u_prev = torch.full((N_INPUT,), cfg.u_min, device=self.device)
        self.population[-1] = self.u_prev
        self.generation = 0
        self._plan_x = self._plan_u = self._plan_cost = None
        self._elites_q = None
        self._meas = None

    @torch.no_grad()
    def step(self, x_meas: np.ndarray | torch.Tensor, x_goal: np.ndarray | torch.Tensor) -> np.ndarray:
        """One generation; returns the input to apply now, (4,) kPa.

        x_meas: (8,) the measured state; x_goal: (8,) constant over the horizon (the paper) or (T, 8) with
        x_goal[i] the goal for the state (i+1)·dt ahead (a previewed reference).
        """
        cfg = self.config
        dev = self.device
        x0 = torch.as_tensor(np.asarray(x_meas, dtype=np.float32), device=dev).reshape(N_STATE)
        goal = torch.as_tensor(np.asarray(x_goal, dtype=np.float32), device=dev)
        if goal.ndim == 1:
            goal = goal.reshape(1, N_STATE).expand(cfg.horizon, N_STATE)
        if goal.shape != (cfg.horizon, N_STATE):
            raise ValueError(f"x_goal: shape {tuple(goal.shape)}, expected (8,) or ({cfg.horizon}, 8)")
        if self.generation > 0:
            self.population = torch.einsum("jk,nkc->njc", self.w_shift, self.population)
        u_seq = torch.einsum("tk,nkc->ntc", self.w_interp, self.population)  # (P, T, 4)
        x = self._rollout(x0, u_seq, self._past(x0) if self.history > 1 else None)
        cost = trajectory_cost(
            x,
            u_seq,
            self.u_prev,
            goal,
            self.q,
            self.q_final,
            self.r,
            x_lo=self.x_lo,
            x_hi=self.x_hi,
            bound_weight=cfg.bound_weight,
        )
        order = torch.argsort(cost)  # +inf (incl. former NaN) sorts last
        best = order[0]
        best_cost = cost[best]
        finite = torch.isfinite(best_cost)
        u_now = torch.where(finite, u_seq[best, 0], self.u_prev)
        self._plan_x, self._plan_u, self._plan_cost = x[best], u_seq[best], best_cost
        # the elite paths are gathered only when asked for (live frames), not on every step
        self._elites_q = (x, order)
        self.population = self._breed(self.population[order[: self.n_elite]], u_now)
        self.u_prev = u_now
        self.generation += 1
        self._last_costs = cost
        return u_now.cpu().numpy().astype(np.float64)  # the one host copy per step

    @property
    def n_finite(self) -> int:
        """How many members had a finite cost at the last step."""
        return 0 if self._last_costs is None else int(torch.isfinite(self._last_costs).sum())

    @property
    def last_cost(self) -> float:
        """The best member's cost at the last step (nan before the first)."""
        return float("nan") if self._plan_cost is None else float(self._plan_cost)

    def elite_angles(self, k: int = 4) -> np.ndarray | None:
        """The predicted (u, v) paths (k, T+1, 2) of the k next-best members at the last step, best first
        (None before the first step; at most :data:`MAX_ELITE_PATHS`). One small host copy, on request only."""
        if self._elites_q is None:
            return None
        x, order = self._elites_q
        pick = order[1 : 1 + min(max(0, k), MAX_ELITE_PATHS)]
        return x[pick][:, :, ANGLES].float().cpu().numpy().astype(np.float64)

    @property
    def last_plan(self) -> Plan | None:
        """The best member's predicted horizon at the last step (None before the first step)."""
        if self._plan_x is None or self._plan_u is None or self._plan_cost is None:
            return None
        t = np.arange(self.config.horizon + 1) * self.config.dt
        return Plan(
            self._plan_x.float().cpu().numpy().astype(np.float64),
            self._plan_u.float().cpu().numpy().astype(np.float64),
            float(self._plan_cost),
            t,
        )

    def generation_flops(self) -> float | None:
        """Model FLOP per generation (P × T one-step evaluations), counted by torch's FLOP counter; None if 0."""
        from torch.utils.flop_counter import FlopCounterMode

        cfg = self.config
        x = torch.zeros(cfg.population, N_STATE, device=self.device)
        u = torch.full((cfg.population, N_INPUT), 200.0, device=self.device)
        counter = FlopCounterMode(display=False)
        with counter, torch.no_grad():
            self.model.step(x, u)
        total = counter.get_total_flops()
        return float(total * cfg.horizon) if total else None

    # ------------------------------------------------------------------ internals
    def _uniform(self, n: int) -> torch.Tensor:
        cfg = self.config
        r = torch.rand(n, cfg.knots, N_INPUT, generator=self.generator, device=self.device)
        return cfg.u_min + (cfg.u_max - cfg.u_min) * r

    def _past(self, x0: torch.Tensor) -> torch.Tensor:
        """Push the measurement x0 (8,) into the buffer; the k − 1 measured states at t − j·dt (j = k−1 … 1),
        oldest first (k − 1, 8)."""
        m = (self.history - 1) * self._hist_stride + 1
        if self._meas is None:
            self._meas = x0.expand(m, N_STATE).clone()
        else:
            self._meas = torch.cat([self._meas[1:], x0[None]])
        return self._meas[: m - 1 : self._hist_stride]

    def _rollout(
        self, x0: torch.Tensor, u_seq: torch.Tensor, past: torch.Tensor | None = None
    ) -> torch.Tensor:
        """States (P, T+1, 8) from x0 under u_seq (P, T, 4); model arithmetic per ``precision``; ``past``
        (k−1, 8) the window of a state-history model, shared by every member and shifted along the rollout."""
        n, horizon, _ = u_seq.shape
        xs = [x0.expand(n, N_STATE)]
        use_bf16 = self.config.precision == "bfloat16"
        with torch.autocast(device_type=self.device.type, dtype=torch.bfloat16, enabled=use_bf16):
            if past is None:
                for t in range(horizon):
                    xs.append(self.rollout_model.step(xs[-1], u_seq[:, t]).float())
            else:
                window = past.expand(n, *past.shape)
                for t in range(horizon):
                    if t > 0:
                        window = torch.cat([window[:, 1:], xs[-2][:, None]], 1)
                    xs.append(self.model.step(xs[-1], u_seq[:, t], window).float())  # type: ignore[call-arg]
        return torch.stack(xs, dim=1)

    def _breed(self, elites: torch.Tensor, u_hold: torch.Tensor) -> torch.Tensor:
        """Next population (P, K, 4) from elites (E, K, 4) sorted best first; all ops batched on device."""
        cfg = self.config
        g, dev = self.generator, self.device
        n_e, n_c = elites.shape[0], self.n_child
        a = torch.randint(0, n_e, (n_c,), generator=g, device=dev)
        b = (a + torch.randint(1, n_e, (n_c,), generator=g, device=dev)) % n_e  # distinct from a
        pick = torch.rand(n_c, cfg.knots, N_INPUT, generator=g, device=dev) < 0.5
        children = torch.where(pick, elites[a], elites[b])
        mutate = torch.rand(n_c, 1, 1, generator=g, device=dev) < cfg.p_mutate
        noise = (2 * torch.rand(n_c, cfg.knots, N_INPUT, generator=g, device=dev) - 1) * cfg.sigma
        children = children + noise * mutate
        strangers = self._uniform(self.n_stranger)
        strangers[-1] = u_hold
        pop = torch.cat([elites, children, strangers], dim=0)
        return pop.clamp(cfg.u_min, cfg.u_max)
