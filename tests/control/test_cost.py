"""The Eq. 7 cost against hand-computed values; NaN never wins."""

from __future__ import annotations

import math

import torch

from core.control.cost import trajectory_cost


def _weights() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    q = torch.tensor([0, 0, 0, 0, 0.1, 0.1, 50.0, 50.0])
    return q, 5 * q, torch.full((4,), 1e-4)


def test_cost_matches_hand_computation() -> None:
    q, qf, r = _weights()
    # one candidate, T = 2: x1 has angle error (0.1, 0), x2 has (0, 0.2) and velocity 1 on u̇.
    x = torch.zeros(1, 3, 8)
    x[0, 1, 6] = 0.1
    x[0, 2, 7] = 0.2
    x[0, 2, 4] = 1.0
    u = torch.tensor([[[110.0, 100, 100, 100], [110.0, 100, 100, 120]]])
    u_prev = torch.full((4,), 100.0)
    goal = torch.zeros(2, 8)
    j = trajectory_cost(x, u, u_prev, goal, q, qf, r)
    stage = 50 * 0.1**2  # x1 with Q
    final = 5 * (50 * 0.2**2 + 0.1 * 1.0**2)  # x2 with Q_f
    effort = 1e-4 * (10**2 + 20**2)  # Δu0 = (10, 0, 0, 0), Δu1 = (0, 0, 0, 20)
    assert math.isclose(float(j[0]), stage + final + effort, rel_tol=1e-5)


def test_goal_rows_apply_to_their_own_steps() -> None:
    q, qf, r = _weights()
    x = torch.zeros(1, 3, 8)
    x[0, 1, 6], x[0, 2, 6] = 0.3, 0.5
    goal = torch.zeros(2, 8)
    goal[0, 6], goal[1, 6] = 0.3, 0.5  # a previewed goal the trajectory follows exactly
    u = torch.full((1, 2, 4), 100.0)
    assert float(trajectory_cost(x, u, torch.full((4,), 100.0), goal, q, qf, r)[0]) == 0.0


def test_state_bound_violations_are_penalised_quadratically() -> None:
    q, qf, r = torch.zeros(8), torch.zeros(8), torch.zeros(4)
    x = torch.zeros(1, 2, 8)
    x[0, 1, 6] = 1.7
    lo, hi = torch.full((8,), -1.5), torch.full((8,), 1.5)
    u = torch.zeros(1, 1, 4)
    j = trajectory_cost(
        x, u, torch.zeros(4), torch.zeros(1, 8), q, qf, r, x_lo=lo, x_hi=hi, bound_weight=100.0
    )
    assert math.isclose(float(j[0]), 100 * 0.2**2, rel_tol=1e-5)


def test_non_finite_costs_become_inf() -> None:
    q, qf, r = _weights()
    x = torch.zeros(3, 2, 8)
    x[1, 1, 6] = float("nan")
    x[2, 1, 7] = float("inf")
    j = trajectory_cost(x, torch.zeros(3, 1, 4), torch.zeros(4), torch.zeros(1, 8), q, qf, r)
    assert float(j[0]) == 0.0 and math.isinf(float(j[1])) and math.isinf(float(j[2]))
    assert int(torch.argmin(j)) == 0
