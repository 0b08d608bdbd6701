"""Piecewise-constant-curvature kinematics (Allen et al. 2020, non-singular), numpy, batched.

(u, v, 0) is the tip's rotation vector relative to the base; S = sin φ/φ, E = (1 − cos φ)/φ² (branch-free via
numpy's normalised sinc). Chamber placement: p1 at +y, p2 at −y, p3 at −x, p4 at +x.
"""

from __future__ import annotations

import numpy as np


def _se(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    phi = np.sqrt((q * q).sum(-1))
    return phi, np.sinc(phi / np.pi), 0.5 * np.sinc(phi / (2 * np.pi)) ** 2


def rotation(q: np.ndarray) -> np.ndarray:
    """R(q): (..., 2) rad → (..., 3, 3), R = I + S[k]× + E[k]×²."""
    u, v = q[..., 0], q[..., 1]
    phi, s, e = _se(q)
    r = np.empty((*q.shape[:-1], 3, 3))
    r[..., 0, 0] = 1 - e * v * v
    r[..., 0, 1] = e * u * v
    r[..., 0, 2] = s * v
    r[..., 1, 0] = e * u * v
    r[..., 1, 1] = 1 - e * u * u
    r[..., 1, 2] = -s * u
    r[..., 2, 0] = -s * v
    r[..., 2, 1] = s * u
    r[..., 2, 2] = np.cos(phi)
    return r


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrices of general rotation vectors w (..., 3) (Rodrigues, branch-free)."""
    phi = np.sqrt((w * w).sum(-1))
    s = np.sinc(phi / np.pi)[..., None, None]
    e = (0.5 * np.sinc(phi / (2 * np.pi)) ** 2)[..., None, None]
    k = np.zeros((*w.shape[:-1], 3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    return np.eye(3) + s * k + e * (k @ k)


def inverse(r: np.ndarray) -> np.ndarray:
    """(u, v) from a relative orientation R (..., 3, 3): φ = atan2(√(R13² + R23²), R33), u = R32/S, v = R13/S."""
    phi = np.arctan2(np.sqrt(r[..., 0, 2] ** 2 + r[..., 1, 2] ** 2), r[..., 2, 2])
    s = np.sinc(phi / np.pi)
    return np.stack([r[..., 2, 1] / s, r[..., 0, 2] / s], -1)


def tip_position(q: np.ndarray, h: float = 0.21) -> np.ndarray:
    """Tip position (..., 3) m: h (E v, −E u, S)."""
    _, s, e = _se(q)
    return h * np.stack([e * q[..., 1], -e * q[..., 0], s], -1)


def disk_frames(q: np.ndarray, h: float = 0.21, n: int = 15) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, 3) and rotations (n, 3, 3) of n disks from base to tip for one q (2,)."""
    fr = np.linspace(0.0, 1.0, n)
    qs = fr[:, None] * q[None, :]
    _, s, e = _se(qs)
    pos = (fr * h)[:, None] * np.stack([e * qs[:, 1], -e * qs[:, 0], s], -1)
    return pos, rotation(qs)
