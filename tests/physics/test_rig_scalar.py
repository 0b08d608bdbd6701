"""The rig's one-run float path (core/plants/rig/scalar.py) is the batched numpy rig, step for step.

Property tests over rig instances, layer switches, mountings, drifts and commands: the two paths agree to
round-off (the series is summed in another order), and the single plant uses the float path.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.plants.rig import RigConfig, RigPlant
from core.plants.rig.config import resolve
from core.plants.rig.drift import DriftConfig
from core.plants.rig.sim import N_RIG, RigSim

DRIFT = {
    "stiffness": {"start_s": 0.05, "duration_s": 0.1, "scale": 1.6},
    "rest_offset": {"start_s": 0.02, "delta": (0.1, -0.05)},
    "leak": {"chamber": 2, "rate": 2.0},
    "payload": {"start_s": 0.1, "mass_kg": 0.8},
    "supply": {"start_s": 0.0, "duration_s": 0.1, "fraction": 0.4},
}

configs = st.builds(
    lambda inst, l2, l3, l4, tilt, drift, delay: RigConfig(
        instance_seed=inst,
        l2_valves=l2,
        l3_nonlinear=l3,
        l4_hysteresis=l4,
        delay_ms=delay,
        joint={"gravity_dir": (0.4, -0.3, -0.87)} if tilt else {},
        drift=DriftConfig.model_validate(drift) if drift else None,
    ),
    st.one_of(st.none(), st.integers(0, 50)),
    st.booleans(),
    st.booleans(),
    st.booleans(),
    st.booleans(),
    st.one_of(st.just({}), st.sampled_from([{k: v} for k, v in DRIFT.items()]), st.just(DRIFT)),
    st.sampled_from([0, 3, 12]),
)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cfg=configs, seed=st.integers(0, 2**16))
def test_property_the_float_path_is_the_batched_rig(cfg: RigConfig, seed: int) -> None:
    rp = resolve(cfg)
    fast, ref = RigSim(rp, [1], scalar=True), RigSim(rp, [1], scalar=False)
    assert fast.scalar is not None and ref.scalar is None
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-50.0, 450.0, (1, 6, 4)), 50, axis=1)  # out of range too: both clamp
    for chunk in np.split(u, 3, axis=1):  # state carried across calls (and the delay buffer)
        a, b = fast.advance(chunk), ref.advance(chunk)
        scale = 1.0 + np.abs(b)
        assert np.all(np.abs(a - b) <= 1e-10 * scale), np.abs(a - b).max()
    assert fast.t == ref.t and fast.x.shape == ref.x.shape == (1, N_RIG)
    assert np.allclose(fast.x, ref.x, rtol=1e-10, atol=1e-10)
    assert np.array_equal(fast.buf, ref.buf)


@pytest.mark.parametrize("phi", [0.0, 0.3, 1.9, 2.3])
def test_the_derivative_matches_both_branches_of_the_series(phi: float) -> None:
    """φ > 2 rad takes the closed form (outside the workspace, but the path must not diverge)."""
    rp = resolve(RigConfig(drift=DriftConfig.model_validate(DRIFT)))
    ref = RigSim(rp, [1], scalar=False)
    fast = RigSim(rp, [1], scalar=True)
    assert fast.scalar is not None
    rng = np.random.default_rng(7)
    x = rng.normal(0.0, 1.0, N_RIG)
    x[:4] = rng.uniform(8.0, 400.0, 4)
    x[14] = 450.0
    ang = rng.uniform(0, 2 * np.pi)
    x[6:8] = phi * np.cos(ang), phi * np.sin(ang)
    u = rng.uniform(8.0, 400.0, 4)
    t = 0.2
    want = ref.derivative(x[None], u[None], t)[0]
    rest = tuple(float(v) for v in ref.mech.rest(t))
    got = np.array(fast.scalar.derivative(x.tolist(), tuple(u.tolist()), rest, t))  # type: ignore[arg-type]
    assert np.allclose(got, want, rtol=1e-11, atol=1e-11)


def test_the_single_plant_steps_on_the_float_path_and_batches_do_not() -> None:
    cfg = RigConfig(l5_sensing=False)
    plant = RigPlant(cfg, seed=3)
    assert plant._sim.scalar is not None
    assert RigSim(resolve(cfg), [1, 2]).scalar is None
    with pytest.raises(ValueError, match="scalar"):
        RigSim(resolve(cfg), [1, 2], scalar=True)
    # two identical runs of the batched path = the plant, step for step
    batch = RigSim(resolve(cfg), [3, 3])
    u = np.array([300.0, 100.0, 250.0, 150.0])
    want = batch.advance(np.broadcast_to(u, (2, 200, 4)))
    plant.step(u, 0.2)
    assert np.allclose(plant.ground_truth(), want[0, -1], rtol=1e-10, atol=1e-12)
    assert np.array_equal(want[0], want[1])
