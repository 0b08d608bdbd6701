"""Splits without leakage, rollout windows, 50 Hz views of fine-grid runs."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from core.data.format import Run
from core.learning.config import AugmentConfig
from core.learning.data import WindowSet, model_rate_views, split_runs, synthetic_windows
from core.learning.dlmpc import DlmpcModel
from core.state import P_MAX, P_MIN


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


def test_synthetic_windows_are_rollouts_from_off_trajectory_states(paper_sim: DlmpcModel) -> None:
    cfg = AugmentConfig(pool=300, angle_max=1.2, switch_prob=0.5)
    x, u = synthetic_windows(paper_sim, cfg, 6, seed=4)
    assert x.shape == (300, 7, 8) and u.shape == (300, 6, 4)
    assert (x[:, 0, :4] >= P_MIN).all() and (x[:, 0, :4] <= P_MAX).all()
    assert (x[:, 0, 6:].abs() <= 1.2).all() and x[:, 0, 6:].abs().max() > 1.0  # spread over the box
    torch.testing.assert_close(x[:, 3], paper_sim.step(x[:, 2], u[:, 2]))
    assert (u >= P_MIN).all() and (u <= P_MAX).all()
    assert (u[:, 1:] != u[:, :-1]).any()  # commands switch within a window
    x2, _ = synthetic_windows(paper_sim, cfg, 6, seed=4)
    assert torch.equal(x, x2)


def test_augmented_surrogate_training_records_its_synthetic_source(
    sim_runs: list[Run], paper_sim: DlmpcModel
) -> None:
    from core.learning.train import train_surrogate
    from tests.learning.test_training import TINY

    cfg = TINY.model_copy(update={"augment": AugmentConfig(pool=128, fraction=0.5)})
    res = train_surrogate(sim_runs, preset=cfg, seed=0, analytical=paper_sim)
    assert res.metadata["augment"] is not None
    assert res.metadata["train_config"]["augment"]["fraction"] == 0.5
    # half of every batch was synthetic: twice the sample·steps of the same run without augmentation
    plain = train_surrogate(sim_runs, preset=TINY, seed=0)
    assert res.metrics["train_sample_steps"] == 2 * plain.metrics["train_sample_steps"]
