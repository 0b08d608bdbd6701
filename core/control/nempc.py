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

import numpy as np
import torch

from core.control.config import NEMPCConfig
from core.control.sampling import MAX_ELITE_PATHS, OneStepModel, Plan, SamplingPlanner, serial_bookkeeping
from core.control.sampling import model_device as _model_device
from core.state import N_INPUT, N_STATE

__all__ = ["MAX_ELITE_PATHS", "NEMPC", "OneStepModel", "Plan", "_model_device"]


class NEMPC(SamplingPlanner):
    """Non-linear evolutionary MPC (the paper, section 3.1).

    model: a batched one-step model with ``step(x, u)`` (surrogate, combined, analytical, hybrid);
    config: :class:`NEMPCConfig`; device: where the population lives (default: the model's device, else cpu).
    The shared frame (rollout, cost, warm-start shift, plan, elite paths) is :class:`SamplingPlanner`'s.
    """

    config: NEMPCConfig

    def __init__(
        self, model: OneStepModel, config: NEMPCConfig | None = None, device: str | torch.device | None = None
    ) -> None:
        cfg = config or NEMPCConfig()
        super().__init__(model, cfg, device)
        self.n_elite, self.n_child, self.n_stranger = cfg.counts()
        self.population = torch.empty(cfg.population, cfg.knots, N_INPUT, device=self.device)
        self.reset()

    # ------------------------------------------------------------------ public API
    def reset(self, x0: np.ndarray | torch.Tensor | None = None) -> None:
        """Fresh uniform population, generator reseeded; the 'last applied input' becomes x0's pressures."""
        self._reset_common(x0)
        self.population = self._uniform(self.config.population)
        self.population[-1] = self.u_prev

    def rollouts_per_step(self) -> int:
        """The population: every member is rolled out once per generation."""
        return self.config.population

    @torch.no_grad()
    def step(self, x_meas: np.ndarray | torch.Tensor, x_goal: np.ndarray | torch.Tensor) -> np.ndarray:
        """One generation; returns the input to apply now, (4,) kPa.

        x_meas: (8,) the measured state; x_goal: (8,) constant over the horizon (the paper) or (T, 8) with
        x_goal[i] the goal for the state (i+1)·dt ahead (a previewed reference).
        """
        cfg = self.config
        with serial_bookkeeping(
            self, cfg.population * (cfg.horizon + 1) * N_STATE
        ):  # the model: every thread
            x0, goal = self._inputs(x_meas, x_goal)
            if self.generation > 0:
                self.population = self.shift(self.population)
            u_seq, x, cost = self._evaluate(x0, goal, self.population, self._past_or_none(x0))
            order = torch.argsort(cost)  # +inf (incl. former NaN) sorts last
            best = order[0]
            finite = torch.isfinite(cost[best])
            u_now = torch.where(finite, u_seq[best, 0], self.u_prev)
            self._keep(x, u_seq, cost, order, best)
            self.population = self._breed(self.population[order[: self.n_elite]], u_now)
            return self._apply(u_now)  # the one host copy per step

    # ------------------------------------------------------------------ internals
    def _uniform(self, n: int) -> torch.Tensor:
        cfg = self.config
        r = torch.rand(n, cfg.knots, N_INPUT, generator=self.generator, device=self.device)
        return cfg.u_min + (cfg.u_max - cfg.u_min) * r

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
