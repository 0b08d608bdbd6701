"""NEMPC: convergence on a known model, bounds, seeding, NaN safety, warm start and the genetic operators."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from core.control import NEMPC, NEMPCConfig
from core.state import default_x0
from tests.control.conftest import ToyJoint


def _goal(u: float, v: float) -> np.ndarray:
    g = np.zeros(8)
    g[6:] = (u, v)
    return g


def _run(ctrl: NEMPC, model: ToyJoint, goal: np.ndarray, steps: int) -> tuple[np.ndarray, list[np.ndarray]]:
    x = torch.as_tensor(default_x0(), dtype=torch.float32)
    ctrl.reset(x.numpy())
    us = []
    for _ in range(steps):
        u = ctrl.step(x.numpy(), goal)
        us.append(u)
        x = model.step(x[None], torch.as_tensor(u, dtype=torch.float32)[None])[0]
    return x.numpy(), us


def test_tracks_a_target_on_an_exact_model(toy: ToyJoint) -> None:
    cfg = NEMPCConfig(population=200, control_dt=0.02, seed=1)
    x, us = _run(NEMPC(toy, cfg), toy, _goal(0.4, -0.3), 80)
    assert np.linalg.norm(x[6:] - [0.4, -0.3]) < 0.02
    assert all(np.all((u >= 8) & (u <= 400)) for u in us)


def test_free_knots_track_too(toy: ToyJoint) -> None:
    cfg = NEMPCConfig(population=300, horizon=5, knots=5, control_dt=0.02, seed=2)
    x, _ = _run(NEMPC(toy, cfg), toy, _goal(-0.5, 0.2), 80)
    assert np.linalg.norm(x[6:] - [-0.5, 0.2]) < 0.03


def test_same_seed_same_commands_other_seed_other_commands(toy: ToyJoint) -> None:
    def commands(seed: int) -> np.ndarray:
        return np.array(_run(NEMPC(toy, NEMPCConfig(population=64, seed=seed)), toy, _goal(0.3, 0.1), 5)[1])

    assert np.array_equal(commands(3), commands(3))
    assert not np.array_equal(commands(3), commands(4))


def test_nan_predictions_never_win() -> None:
    class NanAbove200(ToyJoint):
        def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
            y = super().step(x, u)
            return torch.where((u[:, :1] > 200), torch.full_like(y, float("nan")), y)

    model = NanAbove200()
    ctrl = NEMPC(model, NEMPCConfig(population=128, seed=0))
    _, us = _run(ctrl, model, _goal(0.8, 0.0), 20)  # the target wants p1 high; NaN region is p1 > 200
    assert all(u[0] <= 200 for u in us)
    assert 0 < ctrl.n_finite < 128


def test_all_nan_holds_the_last_input() -> None:
    class AllNan(ToyJoint):
        def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
            return torch.full_like(x, float("nan"))

    ctrl = NEMPC(AllNan(), NEMPCConfig(population=32))
    x0 = default_x0()
    x0[:4] = (120, 130, 140, 150)
    ctrl.reset(x0)
    assert ctrl.step(x0, _goal(0.2, 0.2)).tolist() == [120, 130, 140, 150]
    assert ctrl.n_finite == 0


def test_one_batched_model_call_per_horizon_step(toy: ToyJoint) -> None:
    ctrl = NEMPC(toy, NEMPCConfig(population=500, horizon=7))
    toy.calls = 0
    ctrl.step(default_x0(), _goal(0.1, 0.1))
    assert toy.calls == 7  # the population is evaluated as one batch per step, never member by member


def test_last_plan_starts_at_the_measurement_and_spans_the_horizon(toy: ToyJoint) -> None:
    ctrl = NEMPC(toy, NEMPCConfig(population=64, horizon=4))
    assert ctrl.last_plan is None
    x0 = default_x0()
    x0[6:] = (0.1, -0.2)
    u = ctrl.step(x0, _goal(0.3, 0.3))
    plan = ctrl.last_plan
    assert plan is not None
    assert plan.x.shape == (5, 8) and plan.u.shape == (4, 4) and plan.angles.shape == (5, 2)
    assert np.allclose(plan.x[0], x0, atol=1e-5)
    assert np.allclose(plan.u[0], u)
    assert np.isfinite(plan.cost) and plan.cost == pytest.approx(ctrl.last_cost)


def test_previewed_goal_shape_is_checked(toy: ToyJoint) -> None:
    ctrl = NEMPC(toy, NEMPCConfig(population=32, horizon=3))
    ctrl.step(default_x0(), np.zeros((3, 8)))
    with pytest.raises(ValueError, match="x_goal"):
        ctrl.step(default_x0(), np.zeros((4, 8)))


def test_children_take_each_gene_from_one_of_two_elites(toy: ToyJoint) -> None:
    cfg = NEMPCConfig(
        population=100, knots=3, horizon=5, p_mutate=0.0, elite_fraction=0.1, stranger_fraction=0.1
    )
    ctrl = NEMPC(toy, cfg)
    elites = torch.arange(10 * 3 * 4, dtype=torch.float32).reshape(10, 3, 4) + 8.0  # all genes distinct
    pop = ctrl._breed(elites, torch.full((4,), 50.0))
    n_e, n_c, n_s = cfg.counts()
    assert pop.shape == (100, 3, 4) and (n_e, n_s) == (10, 10)
    assert torch.equal(pop[:10], elites)
    children = pop[n_e : n_e + n_c]
    for gene in np.ndindex(3, 4):
        column = elites[:, gene[0], gene[1]]
        assert torch.isin(children[:, gene[0], gene[1]], column).all()
    assert torch.equal(pop[-1], torch.full((3, 4), 50.0))  # the held last input


def test_mutation_noise_is_bounded_by_sigma(toy: ToyJoint) -> None:
    cfg = NEMPCConfig(population=200, p_mutate=1.0, sigma=5.0, elite_fraction=0.1)
    ctrl = NEMPC(toy, cfg)
    elites = torch.full((20, 1, 4), 200.0)
    pop = ctrl._breed(elites, torch.full((4,), 200.0))
    children = pop[20 : 20 + cfg.counts()[1]]
    dev = (children - 200.0).abs()
    assert dev.max() <= 5.0 and dev.max() > 0.5


def test_warm_start_shifts_the_population_by_one_control_period(toy: ToyJoint) -> None:
    cfg = NEMPCConfig(population=16, horizon=4, knots=4, control_dt=0.02)
    ctrl = NEMPC(toy, cfg)
    seq = torch.tensor([10.0, 20.0, 30.0, 40.0])
    shifted = torch.einsum("jk,nkc->njc", ctrl.w_shift, seq.reshape(1, 4, 1).expand(1, 4, 4))
    assert shifted[0, :, 0].tolist() == [20.0, 30.0, 40.0, 40.0]
    half = NEMPC(toy, cfg.model_copy(update={"control_dt": 0.01}))
    shifted = torch.einsum("jk,nkc->njc", half.w_shift, seq.reshape(1, 4, 1).expand(1, 4, 4))
    assert shifted[0, :, 0].tolist() == pytest.approx([15.0, 25.0, 35.0, 40.0])


def test_config_is_validated() -> None:
    with pytest.raises(ValidationError, match="knots"):
        NEMPCConfig(horizon=3, knots=4)
    with pytest.raises(ValidationError, match="q"):
        NEMPCConfig(q=(1.0, 2.0))
    with pytest.raises(ValidationError):
        NEMPCConfig(population=2)
    with pytest.raises(ValidationError, match="u_min"):
        NEMPCConfig(u_min=300, u_max=200)
    assert NEMPCConfig().population == 1500 and NEMPCConfig().control_dt == 0.01
    assert NEMPCConfig().q_final_diag[6] == 250.0


def test_model_dt_must_match(toy: ToyJoint) -> None:
    with pytest.raises(ValueError, match="dt"):
        NEMPC(toy, NEMPCConfig(dt=0.01))


def test_bfloat16_path_tracks(dlmpc_dir) -> None:  # type: ignore[no-untyped-def]
    from core.learning.dlmpc import load_dlmpc

    model = load_dlmpc(dlmpc_dir, with_error=False)
    ctrl = NEMPC(model, NEMPCConfig(population=128, control_dt=0.02, precision="bfloat16"))
    x = torch.as_tensor(default_x0(), dtype=torch.float32)
    ctrl.reset(x.numpy())
    for _ in range(100):
        u = ctrl.step(x.numpy(), _goal(0.5, -0.4))
        x = model.step(x[None], torch.as_tensor(u, dtype=torch.float32)[None])[0]
    assert np.linalg.norm(x[6:].numpy() - [0.5, -0.4]) < 0.05
