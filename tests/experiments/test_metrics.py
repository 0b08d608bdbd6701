"""compute_metrics against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from core.experiments.metrics import compute_metrics


def test_constant_error_one_segment() -> None:
    t = 0.1 * np.arange(10)
    m = compute_metrics(t, np.tile([1.0, 0.0], (10, 1)), np.zeros((10, 2)))
    assert m["mean_error"] == pytest.approx(1.0) and m["median_error"] == pytest.approx(1.0)
    assert m["std_error"] == pytest.approx(0.0)
    # Σ t_k · 1 · 0.1 = 0.1 · (0 + 0.1 + … + 0.9) = 0.45
    assert m["itae"] == pytest.approx(0.45)
    assert m["itae_u"] == pytest.approx(0.45) and m["itae_v"] == pytest.approx(0.0)


def test_itae_restarts_at_each_step() -> None:
    t = 0.1 * np.arange(10)
    m = compute_metrics(t, np.tile([1.0, 0.0], (10, 1)), np.zeros((10, 2)), segments=np.array([0.0, 0.5]))
    # two segments of five samples: 2 · 0.1 · (0 + 0.1 + 0.2 + 0.3 + 0.4) = 0.2
    assert m["itae"] == pytest.approx(0.2)


def test_euclidean_error_and_per_axis_errors() -> None:
    t = np.array([0.0, 1.0, 2.0, 3.0])
    ref = np.array([[3.0, 4.0], [0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    q = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, -2.0], [0.0, 0.0]])
    m = compute_metrics(t, ref, q)
    e = np.array([5.0, 0.0, 2.0, 1.0])
    assert m["mean_error"] == pytest.approx(2.0)
    assert m["median_error"] == pytest.approx(1.5)
    assert m["std_error"] == pytest.approx(np.sqrt(np.mean((e - 2.0) ** 2)))
    assert m["max_error"] == pytest.approx(5.0)
    assert m["mean_error_u"] == pytest.approx(1.0) and m["mean_error_v"] == pytest.approx(1.5)
    # ITAE: Σ t·e·Δt with Δt = 1: 0·5 + 1·0 + 2·2 + 3·1 = 7
    assert m["itae"] == pytest.approx(7.0)


def test_step_time_statistics_and_deadline_misses() -> None:
    n = 100
    st = np.full(n, 0.004)
    st[-3:] = [0.012, 0.02, 0.05]
    m = compute_metrics(
        np.arange(n) * 0.01, np.zeros((n, 2)), np.zeros((n, 2)), step_time_s=st, control_dt=0.01
    )
    assert m["step_time_ms_median"] == pytest.approx(4.0)
    assert m["step_time_ms_max"] == pytest.approx(50.0)
    assert m["step_time_ms_p99"] == pytest.approx(np.percentile(st * 1e3, 99))
    assert m["deadline_misses"] == 3.0
    assert m["mean_error"] == 0.0 and m["itae"] == 0.0


def test_lengths_must_agree() -> None:
    with pytest.raises(ValueError, match="lengths"):
        compute_metrics(np.zeros(3), np.zeros((2, 2)), np.zeros((3, 2)))
