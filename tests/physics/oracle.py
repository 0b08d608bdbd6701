"""An independent oracle for the joint: kinematics by power series, M and V by Gauss–Legendre quadrature.

Nothing here uses core.physics: the disk integral M(q) = ∫₀ʰ (m/h)[J_pᵀJ_p + J_ωᵀ I_d J_ω] ds is evaluated with
40 Gauss–Legendre nodes, the Jacobians by forward-mode autodiff of the piecewise-constant-curvature kinematics.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch.func import jacfwd, vmap

N_SERIES = 30
NODES, WEIGHTS = np.polynomial.legendre.leggauss(40)


def _series(s: torch.Tensor, offset: int) -> torch.Tensor:
    """Σ_k (−s)^k/(2k+offset)!  (offset 1: sin φ/φ, offset 2: (1 − cos φ)/φ², offset 3: (φ − sin φ)/φ³)."""
    out = torch.zeros_like(s)
    for k in reversed(range(N_SERIES)):
        out = out * (-s) + 1.0 / math.factorial(2 * k + offset)
    return out


def rotation(k: torch.Tensor) -> torch.Tensor:
    """R for rotation vector (u, v, 0): (2,) → (3, 3)."""
    u, v = k[0], k[1]
    s = u * u + v * v
    sc, e = _series(s, 1), _series(s, 2)
    return torch.stack(
        [
            torch.stack([1 - e * v * v, e * u * v, sc * v]),
            torch.stack([e * u * v, 1 - e * u * u, -sc * u]),
            torch.stack([-sc * v, sc * u, 1 - e * s]),
        ]
    )


def disk(q: torch.Tensor, sigma: torch.Tensor, h: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Position (3,) and orientation (3, 3) of the disk at arc length sigma."""
    k = q * (sigma / h)
    u, v = k[0], k[1]
    s = u * u + v * v
    sc, e = _series(s, 1), _series(s, 2)
    pos = sigma * torch.stack([e * v, -e * u, sc])
    return pos, rotation(k)


def mass_matrix(q: torch.Tensor, m: float = 2.0, h: float = 0.21, r: float = 0.16) -> torch.Tensor:
    """M(q) (2, 2) by quadrature, float64."""
    sig = torch.tensor((NODES + 1) * h / 2, dtype=torch.float64)
    w = torch.tensor(WEIGHTS * h / 2, dtype=torch.float64)

    def integrand(sg: torch.Tensor) -> torch.Tensor:
        jp, jr = jacfwd(lambda qq: disk(qq, sg, h))(q)  # (3, 2), (3, 3, 2)
        _, rot = disk(q, sg, h)
        om = torch.einsum("ki,kjn->ijn", rot, jr)  # Rᵀ ∂R/∂q_n, skew
        jw = torch.stack([om[2, 1], om[0, 2], om[1, 0]])  # (3, 2)
        inertia = torch.tensor([r * r / 4, r * r / 4, r * r / 2], dtype=torch.float64)
        return (m / h) * (jp.T @ jp + jw.T @ (inertia[:, None] * jw))

    vals = vmap(integrand)(sig)
    return (w[:, None, None] * vals).sum(0)


def potential(
    q: torch.Tensor, gdir: tuple[float, float, float], m: float = 2.0, h: float = 0.21
) -> torch.Tensor:
    """V(q) = −m g⃗·p_c with the centre of mass by quadrature (g₀ = 9.81)."""
    sig = torch.tensor((NODES + 1) * h / 2, dtype=torch.float64)
    w = torch.tensor(WEIGHTS * h / 2, dtype=torch.float64)
    pos = vmap(lambda sg: disk(q, sg, h)[0])(sig)
    pc = (w[:, None] * pos).sum(0) / h
    return -m * 9.81 * (torch.tensor(gdir, dtype=torch.float64) * pc).sum()
