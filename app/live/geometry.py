"""Small geometry helpers of the live view: rotation matrices to the quaternions viser takes."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def rotation_to_wxyz(r: ArrayLike) -> NDArray[np.float64]:
    """Unit quaternions (w, x, y, z) of rotation matrices. ``r``: (..., 3, 3) → (..., 4), with w ≥ 0.

    Shepperd's method: for each matrix the branch with the largest pivot (batched, no Python loop).
    """
    m = np.asarray(r, dtype=np.float64)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s01, s02, s12 = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    pivots = np.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1
    )
    # Row i: the quaternion scaled by 4·q_i, best conditioned when pivot i is the largest.
    cands = np.stack(
        [
            np.stack([pivots[..., 0], d21, d02, d10], -1),
            np.stack([d21, pivots[..., 1], s01, s02], -1),
            np.stack([d02, s01, pivots[..., 2], s12], -1),
            np.stack([d10, s02, s12, pivots[..., 3]], -1),
        ],
        axis=-2,
    )
    best = np.argmax(pivots, axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)
