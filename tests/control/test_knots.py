"""Knot interpolation is convex, exact at the knots, and shifts sequences in time."""

from __future__ import annotations

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from core.control.knots import interp_matrix, knot_positions


@settings(max_examples=60, deadline=None)
@given(
    horizon=st.integers(1, 40),
    data=st.data(),
)
def test_interpolation_weights_are_convex(horizon: int, data: st.DataObject) -> None:
    k = data.draw(st.integers(1, horizon))
    q = torch.tensor(data.draw(st.lists(st.floats(-5, horizon + 5), min_size=1, max_size=20)))
    w = interp_matrix(q, k, horizon)
    assert w.shape == (len(q), k)
    assert torch.all(w >= 0)
    assert torch.allclose(w.sum(1), torch.ones(len(q), dtype=w.dtype))


@settings(max_examples=40, deadline=None)
@given(horizon=st.integers(2, 30), data=st.data())
def test_interpolated_inputs_stay_within_the_knots(horizon: int, data: st.DataObject) -> None:
    k = data.draw(st.integers(2, horizon))
    knots = torch.tensor(data.draw(st.lists(st.floats(8, 400), min_size=k, max_size=k)), dtype=torch.float64)
    u = interp_matrix(torch.arange(horizon, dtype=torch.float64), k, horizon) @ knots
    assert torch.all(u >= knots.min() - 1e-9) and torch.all(u <= knots.max() + 1e-9)


def test_knots_are_reproduced_exactly_and_linear_between() -> None:
    pos = knot_positions(3, 5)  # 0, 2, 4
    assert pos.tolist() == [0.0, 2.0, 4.0]
    knots = torch.tensor([10.0, 30.0, 20.0], dtype=torch.float64)
    u = interp_matrix(torch.arange(5, dtype=torch.float64), 3, 5) @ knots
    assert u.tolist() == [10.0, 20.0, 30.0, 25.0, 20.0]


def test_one_knot_is_a_constant_sequence() -> None:
    w = interp_matrix(torch.tensor([0.0, 1.5, 7.0]), 1, 5)
    assert w.tolist() == [[1.0], [1.0], [1.0]]


def test_shift_by_one_step_with_a_knot_per_step_moves_the_sequence_forward() -> None:
    t = 6
    knots = torch.arange(t, dtype=torch.float64) * 10
    shifted = interp_matrix(knot_positions(t, t) + 1.0, t, t) @ knots
    assert shifted.tolist() == [10.0, 20.0, 30.0, 40.0, 50.0, 50.0]  # last input held past the end
