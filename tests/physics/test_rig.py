"""The virtual rig: each layer's effect, seeds, instances, and the calibration checks of reality-gap.md."""

from __future__ import annotations

import numpy as np
import pytest

from core.experiments.calibration import (
    FILL_OPERATING_POINTS,
    analytical_steady_angles,
    calibration_commands,
    model_pressure_times,
    model_steady_angles,
    open_loop_gap,
    rig_pressure_times,
    rig_steady_angles,
)
from core.plants.analytical import AnalyticalPlant
from core.plants.rig import DEFAULTS, INSTANCE_RANGES, RigConfig, RigPlant, RigSim, draw_instance, resolve

NO_SENSE = {"l5_sensing": False}
PRESSURE_STEPS = ((200.0, 400.0), (50.0, 350.0), (200.0, 30.0), (350.0, 50.0))


@pytest.fixture(scope="module")
def default_batch() -> dict[str, np.ndarray]:
    """One batched 4.5 s run of the default rig: 28 held commands (read at 4 s), the 4 pressure steps on chamber 1
    and the 3 fill operating points on all four chambers (hold 3 s, step, 1.5 s) side by side."""
    cmds = calibration_commands(24, seed=5)
    steps = [*PRESSURE_STEPS, *FILL_OPERATING_POINTS]
    n = len(cmds) + len(steps)
    u = np.full((n, 4500, 4), 200.0)
    u[: len(cmds)] = cmds[:, None, :]
    for i, (a, b) in enumerate(steps):
        cols = slice(0, 1) if i < len(PRESSURE_STEPS) else slice(None)  # the operating points: all four
        u[len(cmds) + i, :3000, cols] = a
        u[len(cmds) + i, 3000:, cols] = b
    sim = RigSim(resolve(RigConfig(**NO_SENSE)), list(range(n)))
    x0 = np.zeros((n, 8))
    x0[:, :4] = 200.0
    sim.reset(x0)
    x = sim.advance(u)
    tr = x[len(cmds) :, 3000:, 0]
    p0 = tr[:, 0]
    p1 = np.array([b for _, b in steps])
    frac = (tr - p0[:, None]) / (p1 - p0)[:, None]
    t63 = np.array([np.argmax(f >= 1 - np.exp(-1)) * 1e-3 for f in frac])
    k = len(PRESSURE_STEPS)
    return {"cmds": cmds, "q": x[: len(cmds), 4000, 6:8], "t63": t63[:k], "t63_all": t63[k:]}


def _run(cfg: RigConfig, u: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
    sim = RigSim(resolve(cfg), [0])
    sim.reset(x0)
    return sim.advance(u[None])[0]


def test_rig_with_every_layer_off_is_the_analytical_model() -> None:
    cfg = RigConfig(
        l1_params=False,
        l2_valves=False,
        l3_nonlinear=False,
        l4_hysteresis=False,
        l5_sensing=False,
        delay_ms=0,
    )
    rig = RigPlant(cfg)
    ana = AnalyticalPlant()
    u = np.array([350.0, 20.0, 120.0, 260.0])
    rig.step(u, 0.6)
    ana.step(u, 0.6)
    assert np.allclose(rig.ground_truth(), ana.ground_truth(), rtol=1e-10, atol=1e-9)
    assert np.allclose(rig.measure().x, rig.ground_truth())


def test_hysteresis_layer_gives_an_angle_pressure_loop() -> None:
    # a quasi-static staircase 120 → 320 → 120 kPa on p1 (holds of 0.4 s): the dynamic lag has died out at the
    # end of each hold, so a loop in (pressure, angle) there is hysteresis, not lag
    levels = np.concatenate([np.arange(120, 321, 50), np.arange(270, 119, -50)]).astype(float)
    hold = 400
    u = np.full((len(levels) * hold, 4), 200.0)
    u[:, 0] = np.repeat(levels, hold)
    areas = {}
    for hyst in (True, False):
        x = _run(
            RigConfig(l4_hysteresis=hyst, l1_params=False, l2_valves=False, l3_nonlinear=False, **NO_SENSE), u
        )
        p, q = x[hold::hold, 0], x[hold::hold, 6]  # chamber pressure and angle at the end of each hold
        areas[hyst] = float(0.5 * np.sum(p * np.roll(q, -1) - np.roll(p, -1) * q))  # shoelace, closed loop
    assert abs(areas[False]) < 1.0, areas  # rad·kPa: no loop without L4
    assert areas[True] > 10.0, areas  # counter-clockwise: the rising branch lies below the falling one


def test_pressure_rise_and_fall_are_direction_dependent_and_calibrated(default_batch: dict) -> None:
    t63 = default_batch["t63"]
    fill, vent = t63[:2], t63[2:]
    # one chamber stepping (the joint bends, its volume grows): README's 0.54–0.62 s came from all four stepping
    # (the test above); one chamber alone, the networks fill faster still (0.31–0.40 s), the rig in 0.50–0.64 s
    assert np.all((fill >= 0.50) & (fill <= 0.64)), fill
    assert np.all((vent >= 0.07) & (vent <= 0.15)), vent
    # the analytical model's first-order pressures: ≈0.05 s both ways
    assert np.all(fill > 3 * vent.max())
    # the calibration module measures the same protocol
    assert np.allclose(rig_pressure_times(RigConfig(**NO_SENSE), window_s=0.8)[2:], vent, atol=2e-3)


def test_fill_over_the_whole_range_follows_the_real_robot_networks(dlmpc_dir, default_batch: dict) -> None:
    """Issue 16, 13: all four chambers stepping 50→250, 100→300, 200→400 kPa. The paper's real-robot networks take
    ≈0.32, 0.36 and 0.60 s to 63 %: the top of the range fills slowly (supply-limited); the rig once took 0.35 s
    at the top."""
    from core.learning.dlmpc import load_dlmpc

    net = model_pressure_times(load_dlmpc(dlmpc_dir), steps=FILL_OPERATING_POINTS, together=True)
    # the networks' own figures (pinned: this is what the rig is calibrated to)
    assert np.all((net[:2] >= 0.30) & (net[:2] <= 0.40)) and 0.55 <= net[2] <= 0.66, net
    rig = default_batch["t63_all"]
    assert np.all(np.abs(rig - net) <= 0.12 * net), (rig, net)  # within 12 % at every operating point
    assert rig[2] >= 1.5 * rig[1], rig  # supply-limited at the top, as the networks are
    # the calibration module measures the same protocol (interpolated between 1 ms samples)
    mod = rig_pressure_times(RigConfig(**NO_SENSE), steps=FILL_OPERATING_POINTS, together=True, window_s=0.8)
    assert np.allclose(mod, rig, atol=2e-3), (mod, rig)


def test_rest_offset_layer_moves_the_balanced_rest_angle(default_batch: dict) -> None:
    balanced = np.full((1, 4), 200.0)
    q_ana = analytical_steady_angles(None, balanced)[0]
    q_on = default_batch["q"][3]  # README's balanced 200 kPa command
    assert np.allclose(default_batch["cmds"][3], 200.0)
    offset = float(np.linalg.norm(q_on - q_ana))
    assert 0.1 <= offset <= 0.35, offset
    q_off = rig_steady_angles(
        RigConfig(l4_hysteresis=False, l1_params=False, **NO_SENSE), balanced, hold_s=1.5
    )[0]
    assert np.linalg.norm(q_off - q_ana) < 0.01


def test_sensing_layer_reports_noisy_lagged_velocities_and_jittered_samples() -> None:
    rig = RigPlant(RigConfig(), seed=4)
    rig.drain_samples()
    u_hi, u_lo = np.array([320.0, 80.0, 200.0, 200.0]), np.array([80.0, 320.0, 200.0, 200.0])
    meas, true = [], []
    for k in range(120):  # a 2.4 s push-pull at 50 Hz
        rig.step(u_hi if (k // 30) % 2 == 0 else u_lo, 0.02)
        meas.append(rig.measure().x[4])
        true.append(rig.ground_truth()[4])
    samples = rig.drain_samples()
    ts = np.array([s.t for s in samples])
    gaps = np.diff(ts)
    assert 330 < 1 / gaps.mean() < 420  # ≈400 Hz with drops
    assert gaps.std() > 2e-4  # jittered
    m, tr = np.array(meas), np.array(true)
    assert np.std(m - tr) > 0.05  # noisy
    lags = range(0, 6)
    corr = [np.corrcoef(m[lag:], tr[: len(tr) - lag])[0, 1] for lag in lags]
    assert int(np.argmax(corr)) >= 0 and corr[1] > corr[0] - 0.02  # filtered: lags the truth
    # the ground truth is not what the sensors say
    assert not np.allclose(rig.measure().x, rig.ground_truth())


def test_same_seed_same_run_other_seed_other_noise() -> None:
    def run(seed: int) -> np.ndarray:
        rig = RigPlant(RigConfig(), seed=seed)
        rig.step(np.array([300.0, 100.0, 200.0, 200.0]), 0.3)
        return np.array([s.x for s in rig.drain_samples()])

    a, b, c = run(1), run(1), run(2)
    assert np.array_equal(a, b)
    assert a.shape != c.shape or not np.allclose(a, c)


def test_instance_seeds_draw_other_robots_within_documented_ranges() -> None:
    d1, d2 = draw_instance(1), draw_instance(2)
    assert d1 == draw_instance(1)
    assert d1 != d2
    for d in (d1, d2):
        for name, (mode, a) in INSTANCE_RANGES.items():
            base = np.asarray(DEFAULTS[name], float)
            val = np.asarray(d[name], float)
            dev = val / base - 1 if mode == "rel" else val - base
            assert np.all(np.abs(dev) <= a + 1e-12), name
    # explicit overrides win over the instance draw
    rp = resolve(RigConfig(instance_seed=3, mass_scale=2.5, rest_offset=(0.0, 0.0), sample_hz=200))
    assert rp["mass_scale"] == 2.5 and tuple(rp["rest_offset"]) == (0.0, 0.0) and rp["sample_hz"] == 200
    with pytest.raises(ValueError, match=r"overrides\.nope"):
        resolve(RigConfig(overrides={"nope": 1}))
    u = np.tile([300.0, 100.0, 250.0, 150.0], (1500, 1))
    q1 = _run(RigConfig(instance_seed=1, **NO_SENSE), u)[-1, 6:]
    q2 = _run(RigConfig(instance_seed=2, **NO_SENSE), u)[-1, 6:]
    assert np.linalg.norm(q1 - q2) > 0.01


def test_default_rig_steady_angles_match_the_real_robot_networks(dlmpc_dir, default_batch: dict) -> None:
    from core.learning.dlmpc import load_dlmpc

    cmds = default_batch["cmds"]
    net_q = model_steady_angles(load_dlmpc(dlmpc_dir), cmds)
    rig_q = default_batch["q"]
    ana_q = analytical_steady_angles(None, cmds)
    rms = float(np.sqrt(((rig_q - net_q) ** 2).sum(-1).mean()))
    rms_ana = float(np.sqrt(((ana_q - net_q) ** 2).sum(-1).mean()))
    assert rms <= 0.2, rms
    assert rms < 0.6 * rms_ana  # the rig is much closer to the robot than the analytical model is


def test_open_loop_gap_of_the_analytical_model_on_the_default_rig() -> None:
    gap = open_loop_gap(RigConfig(**NO_SENSE), duration_s=10.0, runs=3)
    assert 0.1 <= gap <= 0.4, gap
