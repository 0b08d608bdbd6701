"""The NEMPC cost (the paper's Eq. 7) over a batch of predicted trajectories, NaN-safe."""

from __future__ import annotations

import torch


def trajectory_cost(
    x: torch.Tensor,
    u: torch.Tensor,
    u_prev: torch.Tensor,
    goal: torch.Tensor,
    q: torch.Tensor,
    q_final: torch.Tensor,
    r: torch.Tensor,
    *,
    x_lo: torch.Tensor | None = None,
    x_hi: torch.Tensor | None = None,
    bound_weight: float = 0.0,
) -> torch.Tensor:
    """Cost of each candidate; non-finite costs become +inf so that they never win a selection.

    x: (N, T+1, 8) predicted states (x[:, 0] is the measured state); u: (N, T, 4) inputs (kPa);
    u_prev: (4,) the last applied input; goal: (T, 8) the goal for x_1..x_T; q, q_final: (8,), r: (4,) diagonals;
    x_lo, x_hi: (8,) state bounds, violations penalised by ``bound_weight · violation²``. Returns (N,).
    J = Σ_{t=1}^{T-1} e_tᵀQe_t + e_Tᵀ Q_f e_T + Σ_{t=0}^{T-1} Δu_tᵀRΔu_t (x_0's term is a constant and left out).
    """
    e = x[:, 1:] - goal  # (N, T, 8)
    w = q.expand(e.shape[1], -1).clone()
    w[-1] = q_final
    j = (e * e * w).sum(dim=(1, 2))
    du = torch.diff(u, dim=1, prepend=u_prev.expand(u.shape[0], 1, -1))
    j = j + (du * du * r).sum(dim=(1, 2))
    if bound_weight > 0 and x_lo is not None and x_hi is not None:
        xs = x[:, 1:]
        viol = torch.relu(xs - x_hi) + torch.relu(x_lo - xs)
        j = j + bound_weight * (viol * viol).sum(dim=(1, 2))
    return torch.where(torch.isfinite(j), j, torch.full_like(j, float("inf")))
