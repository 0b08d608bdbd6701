"""Signals, dataset generation (analytical segmented vs continuous, rig resampling), presets, resampling."""

from __future__ import annotations

import numpy as np
import pytest

from core.data.format import load_dataset, save_dataset
from core.data.generate import generate_dataset
from core.data.presets import DATASET_PRESETS, preset_size
from core.physics.params import JointParams
from core.physics.simulate import simulate_continuous, simulate_segmented
from core.resample import hold, interpolate, uniform_grid
from core.signals import SignalError, make_signal
from core.state import default_x0


def test_square_wave_is_seeded_in_range_with_bounded_holds() -> None:
    t = np.arange(20000) * 1e-3
    a = make_signal(None, 20.0, 3)(t)
    assert np.array_equal(a, make_signal(None, 20.0, 3)(t))
    assert not np.array_equal(a, make_signal(None, 20.0, 4)(t))
    assert a.shape == (20000, 4) and a.min() >= 8 and a.max() <= 400
    for c in range(4):
        sw = np.nonzero(np.diff(a[:, c]))[0]
        holds = np.diff(sw) * 1e-3
        assert holds.min() >= 0.1 - 2e-3 and holds.max() <= 1.0 + 2e-3
    # channels switch independently unless synced
    assert not np.array_equal(np.diff(a[:, 0]) != 0, np.diff(a[:, 1]) != 0)
    s = make_signal({"kind": "square", "sync": True, "low": 30, "high": 360}, 20.0, 3)(t)
    assert np.array_equal(np.diff(s[:, 0]) != 0, np.diff(s[:, 1]) != 0)
    assert s.min() >= 30 and s.max() <= 360


def test_steps_sines_ramps_triangles_and_composition() -> None:
    t = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 3.0])
    st = make_signal({"kind": "steps", "times": [0, 1, 2], "values": [[10] * 4, [100] * 4, [300] * 4]}, 3, 0)(
        t
    )
    assert st[:, 0].tolist() == [10, 10, 100, 100, 300, 300]
    sn = make_signal({"kind": "sine", "offset": 200, "amplitude": 100, "frequency": 0.5}, 3, 0)(t)
    assert np.allclose(sn[:, 0], 200 + 100 * np.sin(np.pi * t))
    rp = make_signal({"kind": "ramp", "start": 8, "end": 408, "t0": 1, "t1": 3, "clip": None}, 3, 0)(t)
    assert np.allclose(rp[:, 2], [8, 8, 8, 108, 208, 408])
    tr = make_signal({"kind": "triangle", "low": 0, "high": 100, "period": 2, "clip": None}, 3, 0)(t)
    assert np.allclose(tr[:, 0], [0, 50, 100, 50, 0, 100])
    sm = make_signal(
        {"kind": "sum", "parts": [{"kind": "constant", "value": 100}, {"kind": "constant", "value": 50}]},
        3,
        0,
    )(t)
    assert np.allclose(sm, 150)
    sq = make_signal(
        {
            "kind": "sequence",
            "parts": [{"kind": "constant", "value": 20, "duration": 1}, {"kind": "constant", "value": 90}],
        },
        3,
        0,
    )(t)
    assert sq[:, 0].tolist() == [20, 20, 90, 90, 90, 90]
    assert make_signal({"kind": "constant", "value": 900}, 1, 0)(t).max() == 400  # clipped to the safe range
    with pytest.raises(SignalError, match=r"signal\.kind"):
        make_signal({"kind": "wobble"}, 1, 0)
    with pytest.raises(SignalError, match=r"signal\.bogus"):
        make_signal({"kind": "square", "bogus": 1}, 1, 0)


def test_interpolation_and_hold_onto_a_uniform_grid() -> None:
    rng = np.random.default_rng(0)
    ts = np.sort(rng.uniform(0, 1, 300))
    vals = np.stack([3 * ts + 1, -2 * ts], -1)
    grid = uniform_grid(1.0)
    assert len(grid) == 1001 and grid[-1] == pytest.approx(1.0)
    out = interpolate(ts, vals, grid)
    inside = (grid >= ts[0]) & (grid <= ts[-1])
    assert np.allclose(out[inside], np.stack([3 * grid + 1, -2 * grid], -1)[inside])
    assert np.allclose(out[~inside & (grid < ts[0])], vals[0])
    assert hold(np.array([0.0, 0.5]), np.array([[1.0], [2.0]]), np.array([0.2, 0.5, 0.9]))[:, 0].tolist() == [
        1,
        2,
        2,
    ]
    with pytest.raises(ValueError):
        interpolate(np.array([0.0, 0.0]), np.zeros((2, 1)), grid)


def test_segmented_simulation_agrees_with_the_continuous_run() -> None:
    t = np.arange(3000) * 1e-3
    u = np.stack([make_signal(None, 3.0, s)(t) for s in range(2)])
    x0 = np.tile(default_x0(), (2, 1))
    x0[1, 6] = 0.3
    cont = simulate_continuous(JointParams(), x0, u)
    seg = simulate_segmented(JointParams(), x0, u, segment_s=0.5, warmup_s=1.0)
    assert seg.shape == cont.shape == (2, 3001, 8)
    assert np.array_equal(seg[:, :501], seg[:, :501]) and np.allclose(seg[:, :501], cont[:, :501], atol=1e-12)
    err = np.abs(seg - cont).max(axis=(0, 1))
    assert err[6:].max() < 1e-6 and err[:4].max() < 1e-4
    # a too-short warm-up shows up as a disagreement: the test can fail
    bad = simulate_segmented(JointParams(), x0, u, segment_s=0.5, warmup_s=0.01)
    assert np.abs(bad - cont)[..., 6:].max() > 1e-3


def test_presets() -> None:
    assert preset_size("paper", "analytical") == (12, 250.0)
    assert preset_size("paper", "rig") == (7, 90.0)
    assert set(DATASET_PRESETS) == {"smoke", "quick", "paper"}
    with pytest.raises(KeyError, match="preset"):
        preset_size("huge", "rig")


def test_generate_analytical_dataset_round_trips_with_metadata(tmp_path) -> None:
    ds = generate_dataset(
        "analytical", 2, 2.0, 11, signal={"kind": "square", "hold_min": 0.2, "hold_max": 0.5}
    )
    assert len(ds.runs) == 2 and ds.runs[0].x.shape == (2001, 8)
    r = ds.runs[0]
    assert np.allclose(r.t[1] - r.t[0], 1e-3) and np.array_equal(r.x, r.x_true)
    assert np.allclose(r.x[0], default_x0())
    m = ds.metadata
    assert m["seed"] == 11 and len(m["run_seeds"]) == 2 and m["plant"]["params"]["k_s"] == 36.0
    assert m["signal"]["hold_max"] == 0.5 and "code_revision" in m
    again = generate_dataset(
        "analytical", 2, 2.0, 11, signal={"kind": "square", "hold_min": 0.2, "hold_max": 0.5}
    )
    assert np.array_equal(again.runs[1].x, ds.runs[1].x)
    out = save_dataset(ds, tmp_path / "ds")
    back = load_dataset(out)
    assert np.allclose(back.runs[1].x, ds.runs[1].x) and back.metadata["plant"]["kind"] == "analytical"
    view = back.at_rate(0.02)
    assert len(view.runs[0].t) == 101


def test_generate_rig_dataset_measured_and_true_differ() -> None:
    ds = generate_dataset("rig", 2, 1.5, 5, rig={"instance_seed": 2})
    r = ds.runs[0]
    assert r.x.shape == r.x_true.shape == (1501, 8)
    assert not np.allclose(r.x, r.x_true)
    assert np.abs(r.x[:, 6:] - r.x_true[:, 6:]).mean() < 0.05  # noisy but close angles
    assert ds.metadata["plant"]["config"]["instance_seed"] == 2
    assert 330 < ds.metadata["sensor"]["mean_rate_hz"] < 420
    assert not np.array_equal(ds.runs[0].u, ds.runs[1].u)
    with pytest.raises(ValueError, match="rig"):
        generate_dataset("analytical", 1, 1.0, 0, rig={"instance_seed": 1})
