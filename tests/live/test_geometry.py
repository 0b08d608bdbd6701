"""Rotation → quaternion for viser, checked by converting back with the textbook quaternion matrix."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from app.live.geometry import rotation_to_wxyz
from core.physics import kinematics as kin

coord = st.floats(-3.1, 3.1, allow_nan=False)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@settings(max_examples=80, deadline=None)
@given(coord, coord, coord)
def test_round_trip_for_any_rotation(a: float, b: float, c: float) -> None:
    r = kin.exp_so3(np.array([a, b, c]))  # up to angles near π, where w → 0 and other pivots take over
    q = rotation_to_wxyz(r)
    assert abs(np.linalg.norm(q) - 1) < 1e-12 and q[0] >= 0
    np.testing.assert_allclose(quat_to_matrix(q), r, atol=1e-12)


def test_known_quaternions_and_batching() -> None:
    np.testing.assert_allclose(rotation_to_wxyz(np.eye(3)), [1, 0, 0, 0], atol=1e-15)
    # 90° about +x: (cos 45°, sin 45°, 0, 0); the joint bent by u = π/2 has exactly that tip orientation.
    np.testing.assert_allclose(
        rotation_to_wxyz(kin.rotation(np.array([np.pi / 2, 0.0]))), [2**-0.5, 2**-0.5, 0, 0], atol=1e-12
    )
    # 180° about +z: w = 0.
    np.testing.assert_allclose(np.abs(rotation_to_wxyz(np.diag([-1.0, -1.0, 1.0]))), [0, 0, 0, 1], atol=1e-12)
    qs = np.random.default_rng(0).uniform(-1.5, 1.5, (4, 6, 2))
    out = rotation_to_wxyz(kin.rotation(qs))
    assert out.shape == (4, 6, 4)
    np.testing.assert_allclose(quat_to_matrix(out[2, 3]), kin.rotation(qs[2, 3]), atol=1e-12)
