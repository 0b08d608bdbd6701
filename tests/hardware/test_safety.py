"""The safety layer's pure logic: clamp, rate limit, soft and hard joint limits, state checks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from core.hardware.safety import SafetyConfig, SafetyLayer
from core.state import P_MAX, P_MIN, Q_LIMIT

anything = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=100, deadline=None)
@given(u=st.lists(anything, min_size=4, max_size=4), q=st.lists(st.floats(-3, 3), min_size=2, max_size=2))
def test_every_command_leaves_in_the_safe_range(u: list[float], q: list[float]) -> None:
    layer = SafetyLayer()
    out = layer.filter_command(np.array(u), 0.0, np.array(q)).u
    assert out.shape == (4,)
    assert np.all(np.isfinite(out)) and np.all(out >= P_MIN) and np.all(out <= P_MAX)


@settings(max_examples=60, deadline=None)
@given(
    u1=st.lists(st.floats(8, 400), min_size=4, max_size=4),
    u2=st.lists(st.floats(8, 400), min_size=4, max_size=4),
    dt=st.floats(1e-4, 0.1),
    rate=st.floats(100, 50000),
)
def test_rate_limit_bounds_the_change_per_second(
    u1: list[float], u2: list[float], dt: float, rate: float
) -> None:
    layer = SafetyLayer(SafetyConfig(max_rate_kpa_s=rate))
    a = layer.filter_command(np.array(u1), 1.0, None).u
    b = layer.filter_command(np.array(u2), 1.0 + dt, None).u
    assert np.all(np.abs(b - a) <= rate * dt + 1e-9)
    # and it moves as far as it may toward the request
    expect = np.clip(np.array(u2), a - rate * dt, a + rate * dt)
    np.testing.assert_allclose(b, expect, atol=1e-9)


def test_soft_limit_only_lets_commands_drive_the_joint_back() -> None:
    layer = SafetyLayer()
    past = Q_LIMIT + 0.05
    # u past +limit: p1 (bends +u) may not exceed p2; v past -limit: p4 (bends -v) may not exceed p3
    res = layer.filter_command(np.array([300.0, 50.0, 20.0, 250.0]), 0.0, np.array([past, -past]))
    np.testing.assert_allclose(res.u, [50.0, 50.0, 20.0, 20.0])
    assert res.soft_limited == (True, True)
    layer.reset()
    # driving back is untouched
    back = layer.filter_command(np.array([50.0, 300.0, 250.0, 20.0]), 0.0, np.array([past, -past]))
    np.testing.assert_allclose(back.u, [50.0, 300.0, 250.0, 20.0])
    assert back.soft_limited == (False, False)


@settings(max_examples=60, deadline=None)
@given(
    u=st.lists(st.floats(8, 400), min_size=4, max_size=4),
    q=st.lists(st.floats(-2.5, 2.5), min_size=2, max_size=2),
)
def test_soft_limit_never_raises_a_pressure(u: list[float], q: list[float]) -> None:
    layer = SafetyLayer()
    out = layer.filter_command(np.array(u), 0.0, np.array(q)).u
    assert np.all(out <= np.array(u) + 1e-12)


def test_state_checks_stop_on_non_finite_and_past_the_hard_limit() -> None:
    layer = SafetyLayer()
    x = np.array([8, 8, 8, 8, 0, 0, 0.1, -0.2], dtype=float)
    assert layer.check_state(x) is None
    bad = x.copy()
    bad[4] = np.nan
    assert layer.check_state(bad)[0] == "invalid_state"  # type: ignore[index]
    far = x.copy()
    far[7] = -(layer.config.hard_joint_limit_rad + 0.01)
    assert layer.check_state(far)[0] == "joint_limit"  # type: ignore[index]


@pytest.mark.parametrize(
    "kwargs",
    [
        {"p_min": 5.0},
        {"p_max": 450.0},
        {"safe_pressure_kpa": (8.0, 8.0, 8.0, 500.0)},
        {"soft_joint_limit_rad": 2.0, "hard_joint_limit_rad": 1.0},
        {"p_min": 300.0, "p_max": 100.0},
    ],
)
def test_config_refuses_unsafe_limits(kwargs: dict) -> None:
    with pytest.raises(ValidationError):
        SafetyConfig(**kwargs)
