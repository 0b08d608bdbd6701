"""The drifting rig (core/plants/rig/drift.py): no drift is bit-identical, a drift acts only after its start, each
kind changes what it should, the batched runs and the single plant agree, the drift is validated and recorded."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from core.experiments.spec import ExperimentSpec
from core.plants.rig import RigConfig, RigPlant, simulate_rig_runs
from core.plants.rig.drift import DriftConfig

U = np.array([300.0, 100.0, 250.0, 150.0])


def _plant_run(
    cfg: RigConfig, seconds: float, seed: int = 3, u: np.ndarray = U
) -> tuple[np.ndarray, np.ndarray]:
    """(measured, true) states (n, 8) of the single plant at 50 Hz under one held command u (4,) kPa."""
    plant = RigPlant(cfg, seed=seed)
    meas, true = [], []
    for _ in range(round(seconds / 0.02)):
        plant.step(u, 0.02)
        meas.append(plant.measure().x.copy())
        true.append(plant.ground_truth())
    return np.array(meas), np.array(true)


def test_no_drift_is_bit_identical() -> None:
    base = _plant_run(RigConfig(), 1.0)
    for drift in (None, DriftConfig(), DriftConfig(seed=5, start_jitter_s=2.0)):
        got = _plant_run(RigConfig(drift=drift), 1.0)
        assert np.array_equal(got[0], base[0]) and np.array_equal(got[1], base[1])


DRIFTS = {
    "stiffness": {"stiffness": {"start_s": 0.4, "duration_s": 0.3, "scale": 1.8}},
    "rest_offset": {"rest_offset": {"start_s": 0.4, "duration_s": 0.0, "delta": (0.2, -0.1)}},
    "leak": {"leak": {"start_s": 0.4, "duration_s": 0.1, "chamber": 1, "rate": 3.0}},
    "payload": {"payload": {"start_s": 0.4, "mass_kg": 2.0}},
    "supply": {"supply": {"start_s": 0.4, "duration_s": 0.2, "fraction": 0.5}},
}


@pytest.mark.parametrize("kind", list(DRIFTS))
def test_a_drift_changes_the_dynamics_only_after_its_start(kind: str) -> None:
    cfg = RigConfig(l5_sensing=False, drift=DriftConfig.model_validate(DRIFTS[kind]))
    base = _plant_run(RigConfig(l5_sensing=False), 1.0)[1]
    got = _plant_run(cfg, 1.0)[1]
    before = 0.4 / 0.02 - 1  # rows 0..18 end at t ≤ 0.38 s + one step: all before the start at 0.4 s
    assert np.array_equal(got[: int(before)], base[: int(before)])
    assert np.abs(got[-5:] - base[-5:]).max() > 1e-4


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    start=st.floats(0.1, 0.5),
    scale=st.floats(0.3, 3.0).filter(lambda s: abs(s - 1) > 0.1),
    mass=st.floats(0.0, 5.0),
)
def test_property_nothing_changes_before_the_start(start: float, scale: float, mass: float) -> None:
    drift = DriftConfig(
        stiffness={"start_s": start, "duration_s": 0.2, "scale": scale},
        payload={"start_s": start, "mass_kg": mass},
    )
    n = 700
    u = np.broadcast_to(U, (1, n + 1, 4)).copy()
    a = simulate_rig_runs(RigConfig(l5_sensing=False), u, 1e-3, [1])
    b = simulate_rig_runs(RigConfig(l5_sensing=False, drift=drift), u, 1e-3, [1])
    k = int(np.floor(start / 1e-3))  # state k is reached by steps that all start before t = start
    assert np.array_equal(a.x_true[:, : k + 1], b.x_true[:, : k + 1])
    assert not np.array_equal(a.x_true[:, -1], b.x_true[:, -1])


def test_the_directions_of_the_drifts() -> None:
    base = _plant_run(RigConfig(l5_sensing=False), 3.0)[1][-1]
    stiff = _plant_run(RigConfig(l5_sensing=False, drift=DriftConfig(stiffness={"scale": 2.0})), 3.0)[1][-1]
    assert np.abs(stiff[6:8]).sum() < np.abs(base[6:8]).sum()  # stiffer: bends less under the same pressures
    even = np.full(4, 200.0)  # balanced pressures: the joint rests near its rest configuration
    rest = _plant_run(RigConfig(l5_sensing=False), 3.0, u=even)[1][-1]
    shifted = _plant_run(
        RigConfig(l5_sensing=False, drift=DriftConfig(rest_offset={"delta": (0.3, 0.0)})), 3.0, u=even
    )[1][-1]
    assert (
        0.08 < shifted[6] - rest[6] < 0.35
    )  # rest +0.3 rad: u follows (creep and hysteresis hold some back)
    leak = _plant_run(RigConfig(l5_sensing=False, drift=DriftConfig(leak={"chamber": 1, "rate": 5.0})), 3.0)[
        1
    ][-1]
    assert (
        leak[0] < base[0] - 5 and abs(leak[2] - base[2]) < 5
    )  # chamber 1 holds less; chamber 3 about the same
    sag = _plant_run(RigConfig(l5_sensing=False, drift=DriftConfig(supply={"fraction": 0.5})), 3.0)[1][-1]
    assert sag[0] < base[0] - 20  # 300 kPa cannot be held from a supply of 220 kPa gauge


def test_batched_runs_and_the_single_plant_agree() -> None:
    drift = DriftConfig(stiffness={"start_s": 0.2, "duration_s": 0.3, "scale": 1.5}, leak={"rate": 1.0})
    cfg = RigConfig(l5_sensing=False, drift=drift)
    n = 500
    u = np.broadcast_to(U, (1, n + 1, 4)).copy()
    runs = simulate_rig_runs(cfg, u, 1e-3, [3])
    plant = RigPlant(cfg, seed=3)
    plant.step(U, 0.5)
    assert np.allclose(plant.ground_truth(), runs.x_true[0, n], atol=1e-12)
    assert runs.describe["config"]["drift"]["stiffness"]["scale"] == 1.5
    assert runs.describe["drift_starts"] == {"stiffness": 0.2, "leak": 0.0}


def test_jittered_starts_are_seeded_and_settled_is_the_end_state() -> None:
    d = DriftConfig(stiffness={"start_s": 10, "duration_s": 5, "scale": 2}, payload={"start_s": 10}, seed=4,
                    start_jitter_s=3)  # fmt: skip
    s1, s2 = d.resolved_starts(), DriftConfig.model_validate(d.model_dump()).resolved_starts()
    assert s1 == s2 and s1["stiffness"] != s1["payload"] and all(7 <= v <= 13 for v in s1.values())
    assert d.model_copy(update={"seed": 5}).resolved_starts() != s1
    settled = d.settled()
    assert settled.resolved_starts() == {"stiffness": 0.0, "payload": 0.0}
    assert settled.stiffness is not None and settled.stiffness.scale == 2 and settled.end_s() == 0.0


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"stiffness": {"scale": 9}}, "scale"),
        ({"leak": {"chamber": 5}}, "chamber"),
        ({"rest_offset": {"delta": [0.9, 0]}}, "delta"),
        ({"supply": {"fraction": 1.5}}, "fraction"),
        ({"payload": {"start_s": -1}}, "start_s"),
        ({"wobble": {}}, "wobble"),
    ],
)
def test_bad_drifts_are_refused_naming_the_field(body: dict, field: str) -> None:
    with pytest.raises(ValidationError) as exc:
        ExperimentSpec.model_validate({"plant": {"plant": "rig", "drift": body}})
    assert field in str(exc.value)


def test_the_drift_is_part_of_the_experiment_spec() -> None:
    spec = ExperimentSpec.model_validate(
        {"plant": {"plant": "rig", "instance_seed": 3, "drift": {"payload": {"start_s": 5, "mass_kg": 1}}}}
    )
    dumped = spec.model_dump(mode="json")
    assert dumped["plant"]["drift"]["payload"] == {"start_s": 5.0, "duration_s": 0.0, "mass_kg": 1.0}
    plant = spec.plant.build()  # type: ignore[union-attr]
    desc: dict = plant.describe()
    assert desc["config"]["drift"]["payload"]["mass_kg"] == 1.0
