"""The plant interface across kinds: factory, learned-model plant, clamping, seeds, ground truth."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from core.experiments.spec import PlantContext, build_plant
from core.learning.plant import LearnedPlant
from core.physics.model import AnalyticalStepModel
from core.plants.analytical import AnalyticalPlant
from core.plants.registry import make_plant, plant_kinds
from core.plants.rig import RigPlant


def test_factory_builds_each_kind_and_rejects_unknown() -> None:
    assert isinstance(make_plant({"plant": "analytical", "params": {"k_s": 20.0}}), AnalyticalPlant)
    assert make_plant({"plant": "analytical", "k_s": 20.0}).params.k_s == 20.0  # type: ignore[attr-defined]
    rig = make_plant({"plant": "rig", "instance_seed": 4})
    assert isinstance(rig, RigPlant) and rig.params.config.instance_seed == 4
    with pytest.raises(ValueError, match="plant"):
        make_plant({"plant": "teapot"})
    with pytest.raises(ValueError):
        make_plant({"plant": "analytical", "bogus": 1})
    with pytest.raises(ValueError, match="seed"):  # the plant's seed is the experiment's, not the spec's
        make_plant({"plant": "rig", "seed": 2})


def test_every_kind_registers_itself_from_its_own_layer() -> None:
    import core.experiments.spec  # noqa: F401 - importing the spec registers the learned plant and the robot

    assert set(plant_kinds()) == {"analytical", "rig", "learned", "hardware"}


def test_plants_clamp_commands_at_the_boundary() -> None:
    a, b = AnalyticalPlant(), AnalyticalPlant()
    a.step(np.array([900.0, -50.0, np.nan, 200.0]), 0.2)
    b.step(np.array([400.0, 8.0, 8.0, 200.0]), 0.2)
    assert np.array_equal(a.ground_truth(), b.ground_truth())
    assert a.measure().u.tolist() == [400.0, 8.0, 8.0, 200.0]
    samples = a.drain_samples()
    assert len(samples) == 201 and samples[-1].t == pytest.approx(0.2)
    assert a.drain_samples() == []


def test_learned_plant_steps_the_model_at_its_own_rate() -> None:
    model = AnalyticalStepModel()
    plant = LearnedPlant(model)
    assert plant.dt == 0.02
    plant.step(np.array([300.0, 8.0, 8.0, 8.0]), 0.1)
    assert plant.t == pytest.approx(0.1)
    x = torch.tensor([[8.0, 8, 8, 8, 0, 0, 0, 0]], dtype=torch.float64)
    for _ in range(5):
        x = model.step(x, torch.tensor([[300.0, 8, 8, 8]], dtype=torch.float64))
    assert np.allclose(plant.ground_truth(), x[0].numpy(), atol=1e-4)
    assert np.array_equal(plant.measure().x, plant.ground_truth())  # no sensing layer


def test_learned_plant_sensing_layer_is_seeded_and_separate_from_truth() -> None:
    def run(seed: int) -> tuple[np.ndarray, np.ndarray]:
        p = LearnedPlant(AnalyticalStepModel(), sensing=True, seed=seed)
        p.step(np.array([300.0, 100.0, 8.0, 8.0]), 0.2)
        return p.measure().x, p.ground_truth()

    (m1, t1), (m2, t2), (m3, _) = run(1), run(1), run(2)
    assert np.array_equal(m1, m2) and np.array_equal(t1, t2)
    assert not np.allclose(m1, t1) and not np.array_equal(m1, m3)
    assert np.all(m1[:4] == np.round(m1[:4]))  # quantised pressures


def test_learned_plant_from_the_paper_networks(dlmpc_dir) -> None:
    ctx = PlantContext(paper_dir=dlmpc_dir)
    real = build_plant({"plant": "learned", "model": {"kind": "paper", "net": "combined"}}, ctx)
    sim = build_plant({"plant": "learned", "model": {"kind": "paper", "net": "surrogate"}}, ctx)
    for p in (real, sim):
        p.reset(np.array([200.0, 200, 200, 200, 0, 0, 0, 0]))
        p.step(np.array([300.0, 100.0, 250.0, 150.0]), 4.0)
    # README: simulator (0.78, 0.46) vs robot (1.30, 0.83)
    assert np.allclose(sim.ground_truth()[6:], [0.78, 0.46], atol=0.05)
    assert np.allclose(real.ground_truth()[6:], [1.30, 0.83], atol=0.05)
    assert real.describe()["model"] == {"kind": "paper", "net": "combined"}
    # the bundle path goes through core.learning.bundle.load_bundle (which also reads the paper's format)
    via_bundle = build_plant({"plant": "learned", "model": {"kind": "bundle", "path": str(dlmpc_dir)}})
    via_bundle.reset(np.array([200.0, 200, 200, 200, 0, 0, 0, 0]))
    via_bundle.step(np.array([300.0, 100.0, 250.0, 150.0]), 4.0)
    assert np.allclose(via_bundle.ground_truth(), real.ground_truth(), atol=1e-4)
    with pytest.raises(ValueError, match="paper_dir"):  # no configured paper networks
        build_plant({"plant": "learned", "sensing": True})
