"""Splits without leakage, rollout windows, 50 Hz views of fine-grid runs."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from core.data.format import Run
from core.learning.data import WindowSet, model_rate_views, split_runs


def _runs(lengths: list[int], dt: float = 0.02) -> list[Run]:
    out = []
    for i, n in enumerate(lengths):
        t = np.arange(n) * dt
        x = np.zeros((n, 8))
        x[:, 0] = i * 1e6 + np.arange(n)  # a unique tag per sample: run and index
        out.append(Run(t, np.full((n, 4), 100.0), x, None, f"r{i}"))
    return out


def _tags(runs: list[Run]) -> set[float]:
    return {float(v) for r in runs for v in r.x[:, 0]}


@settings(max_examples=40, deadline=None)
@given(
    lengths=st.lists(st.integers(20, 200), min_size=1, max_size=6),
    frac=st.floats(0.1, 0.6),
    mode=st.sampled_from(["runs", "blocks"]),
    seed=st.integers(0, 1000),
)
def test_split_has_no_overlap_and_loses_nothing(
    lengths: list[int], frac: float, mode: str, seed: int
) -> None:
    runs = _runs(lengths)
    sp = split_runs(runs, frac, mode=mode, seed=seed)  # type: ignore[arg-type]
    train, val = _tags(sp.train), _tags(sp.val)
    assert train and val
    assert not train & val
    assert train | val == _tags(runs)
    if mode == "runs" and len(runs) >= 2:
        assert not {r.name for r in sp.train} & {r.name for r in sp.val}
    # windows are drawn inside each piece, so none spans the train/val boundary
    ws = WindowSet(sp.train)
    idx = ws.starts(5)
    x, _ = ws.batch(idx, 5)
    assert torch_diff_ok(x[:, :, 0].numpy())


def torch_diff_ok(tags: np.ndarray) -> bool:
    """Every window is consecutive samples of one run."""
    return bool(np.all(np.diff(tags, axis=1) == 1.0))


def test_split_is_seeded() -> None:
    runs = _runs([50] * 8)
    a = split_runs(runs, 0.3, seed=5)
    b = split_runs(runs, 0.3, seed=5)
    assert [r.name for r in a.val] == [r.name for r in b.val]
    assert 1 <= len(a.val) <= 4


def test_windows_hold_states_and_the_commands_between_them() -> None:
    runs = _runs([30, 12])
    runs[1].u[:] = np.arange(12)[:, None]
    ws = WindowSet(runs)
    starts = ws.starts(10)
    assert len(starts) == (30 - 10) + (12 - 10)
    x, u = ws.batch(starts[-1:], 10)
    assert x.shape == (1, 11, 8) and u.shape == (1, 10, 4)
    assert x[0, 0, 0] == 1e6 + 1 and u[0, 0, 0] == 1 and u[0, -1, 0] == 10


def test_fine_grid_runs_give_distinct_phase_views() -> None:
    run = _runs([2001], dt=0.001)[0]
    views = model_rate_views(run, 4)
    assert len(views) == 4
    assert [float(v.t[0]) for v in views] == [0.0, 0.005, 0.01, 0.015]
    assert all(abs(v.dt - 0.02) < 1e-12 for v in views)
    assert len(model_rate_views(_runs([100])[0], 4)) == 1
