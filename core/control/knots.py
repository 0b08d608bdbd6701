"""Knot-point parameterisation of input sequences: convex (linear) interpolation between knots."""

from __future__ import annotations

import torch


def knot_positions(n_knots: int, horizon: int) -> torch.Tensor:
    """Positions (in model steps) of ``n_knots`` knots spread evenly over steps 0 .. horizon−1. Shape (K,)."""
    if n_knots == 1:
        return torch.zeros(1, dtype=torch.float64)
    return torch.linspace(0.0, horizon - 1, n_knots, dtype=torch.float64)


def interp_matrix(query: torch.Tensor, n_knots: int, horizon: int) -> torch.Tensor:
    """Weights W (Q, K) with ``u(query) = W @ knots``: linear between neighbouring knots, held past the ends.

    Every row is non-negative and sums to 1 (convex), so interpolated inputs stay inside the knots' bounds.
    query: (Q,) positions in model steps (float); returns float64.
    """
    pos = knot_positions(n_knots, horizon)
    q = query.to(torch.float64).reshape(-1)
    w = torch.zeros(q.numel(), n_knots, dtype=torch.float64)
    if n_knots == 1:
        w[:, 0] = 1.0
        return w
    qc = q.clamp(float(pos[0]), float(pos[-1]))
    spacing = float(pos[1] - pos[0])
    j = torch.clamp(torch.floor((qc - pos[0]) / spacing).long(), 0, n_knots - 2)
    frac = ((qc - pos[j]) / spacing).clamp(0.0, 1.0)
    rows = torch.arange(q.numel())
    w[rows, j] = 1.0 - frac
    w[rows, j + 1] += frac
    return w
