"""Every planner of the seam (NEMPC, MPPI, iCEM, predictive sampling) passes the same property tests; MPPI matches
pytorch_mppi on the same model, seed and budget."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
import torch
from pydantic import TypeAdapter, ValidationError

from core.control.cem import CEM, CEMConfig
from core.control.config import NEMPCConfig
from core.control.mppi import MPPI, MPPIConfig, ReferenceMPPI
from core.control.planners import (
    PlannerSpec,
    make_planner,
    planner_config_classes,
    rollout_budget,
    with_budget,
)
from core.control.predictive import PredictiveSamplingConfig
from core.control.sampling import colored_noise, gaussian
from core.physics.model import AnalyticalStepModel
from core.state import default_x0
from tests.control.conftest import ToyJoint

#: Small populations: every planner at about 64 rollouts per step.
SPECS: dict[str, dict[str, Any]] = {
    "nempc": {"planner": "nempc", "population": 64},
    "mppi": {"planner": "mppi", "samples": 64},
    "cem": {"planner": "cem", "samples": 24, "iterations": 2},
    "ps": {"planner": "ps", "samples": 64},
}
KINDS = sorted(SPECS)


def _spec(kind: str, **over: Any) -> dict[str, Any]:
    return {**SPECS[kind], **over}


def _goal(u: float, v: float) -> np.ndarray:
    g = np.zeros(8)
    g[6:] = (u, v)
    return g


def _run(planner: Any, model: Any, goal: np.ndarray, steps: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """Closed loop on the planner's own model (an exact model); (final state, applied inputs)."""
    x = torch.as_tensor(default_x0(), dtype=torch.float32)
    planner.reset(x.numpy())
    us = []
    for _ in range(steps):
        u = planner.step(x.numpy(), goal)
        us.append(u)
        x = model.step(x[None], torch.as_tensor(u, dtype=torch.float32)[None])[0]
    return x.numpy(), us


class Recording(ToyJoint):
    """ToyJoint that records the extremes of every input it is asked to roll out."""

    def __init__(self) -> None:
        super().__init__()
        self.lo = float("inf")
        self.hi = float("-inf")

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        self.lo = min(self.lo, float(u.min()))
        self.hi = max(self.hi, float(u.max()))
        return super().step(x, u)


class NanAbove200(ToyJoint):
    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        y = super().step(x, u)
        return torch.where(u[:, :1] > 200, torch.full_like(y, float("nan")), y)


class AllNan(ToyJoint):
    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return torch.full_like(x, float("nan"))


# ---------------------------------------------------------------------------------------------- the spec union
def test_the_spec_union_parses_every_planner_and_names_bad_fields() -> None:
    ta: TypeAdapter[Any] = TypeAdapter(PlannerSpec)
    assert set(planner_config_classes()) == {"nempc", "mppi", "cem", "ps"}
    assert isinstance(ta.validate_python({"population": 32}), NEMPCConfig)  # no key: NEMPC
    assert isinstance(ta.validate_python({"planner": "mppi", "temperature": 2.0}), MPPIConfig)
    assert isinstance(ta.validate_python({"planner": "cem", "iterations": 4}), CEMConfig)
    assert isinstance(ta.validate_python({"planner": "ps", "sigma": 5.0}), PredictiveSamplingConfig)
    with pytest.raises(ValidationError, match="temperature"):
        ta.validate_python({"planner": "mppi", "temperature": 0.0})
    with pytest.raises(ValidationError, match="population"):
        ta.validate_python({"planner": "mppi", "population": 100})  # extra="forbid": MPPI has samples
    with pytest.raises(ValidationError, match="sigma"):
        ta.validate_python({"planner": "ps", "sigma": float("nan")})
    with pytest.raises(ValidationError, match="knots"):
        ta.validate_python({"planner": "cem", "horizon": 3, "knots": 4})
    with pytest.raises(ValidationError, match="u_min"):
        ta.validate_python({"planner": "ps", "u_min": 2.0})  # pressures stay in 8–400 kPa
    with pytest.raises(ValidationError):
        ta.validate_python({"planner": "ilqr"})
    with pytest.raises(ValueError, match="planner"):
        make_planner({"planner": "ilqr"}, ToyJoint())
    spec = MPPIConfig(samples=100, sigma=3.0)
    assert ta.validate_python(spec.model_dump(mode="json")) == spec  # round trip through JSON


@pytest.mark.parametrize("kind", KINDS)
def test_the_rollout_budget_is_what_a_step_rolls_out(kind: str) -> None:
    toy = ToyJoint()
    spec = with_budget(_spec(kind, horizon=3), 90)
    p = make_planner(spec, toy)
    assert rollout_budget(spec) == p.rollouts_per_step()
    assert rollout_budget(spec) <= 90 and (kind == "cem" or rollout_budget(spec) == 90)
    rows = 0

    class Counting(ToyJoint):
        def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
            nonlocal rows
            rows += x.shape[0]
            return super().step(x, u)

    p = make_planner(spec, Counting())
    p.step(default_x0(), _goal(0.1, 0.1))
    assert rows == 3 * rollout_budget(spec)  # × horizon one-step evaluations, all batched (next test)
    with pytest.raises(ValueError, match="rollouts"):
        with_budget(_spec(kind), 0)


@pytest.mark.parametrize("kind", KINDS)
def test_one_batched_model_call_per_horizon_step_and_iteration(kind: str, toy: ToyJoint) -> None:
    p = make_planner(_spec(kind, horizon=7), toy)
    toy.calls = 0
    p.step(default_x0(), _goal(0.1, 0.1))
    iterations = SPECS[kind].get("iterations", 1)
    assert toy.calls == 7 * iterations  # never member by member


# ---------------------------------------------------------------------------------------------- properties
@pytest.mark.parametrize("kind", KINDS)
def test_inputs_never_leave_the_bounds(kind: str) -> None:
    model = Recording()
    # a target beyond reach pushes every planner against its bounds; σ large so that samples overshoot them
    sig = {"nempc": {"sigma": 200.0}, "cem": {"sigma": 400.0}}.get(kind, {"sigma": 300.0})
    spec = _spec(kind, u_min=50.0, u_max=300.0, knots=3, horizon=4, **sig)
    _, us = _run(make_planner(spec, model), model, _goal(1.5, -1.5), 12)
    assert model.lo >= 50.0 and model.hi <= 300.0  # every rolled-out input, not only the applied ones
    assert model.lo == 50.0 and model.hi == 300.0  # and the bounds were reached
    assert all(np.all((u >= 50.0) & (u <= 300.0)) for u in us)


@pytest.mark.parametrize("kind", KINDS)
def test_nan_predictions_are_never_applied(kind: str) -> None:
    model = NanAbove200()
    p = make_planner(_spec(kind, seed=1), model)
    _, us = _run(p, model, _goal(0.8, 0.0), 15)  # the target wants p1 high; the NaN region is p1 > 200
    assert all(np.all(np.isfinite(u)) and u[0] <= 200.0 for u in us)
    assert np.isfinite(p.last_cost)
    assert 0 < p.n_finite < p.rollouts_per_step()


@pytest.mark.parametrize("kind", KINDS)
def test_all_nan_holds_the_last_input(kind: str) -> None:
    p = make_planner(_spec(kind), AllNan())
    x0 = default_x0()
    x0[:4] = (120, 130, 140, 150)
    p.reset(x0)
    for _ in range(3):
        assert p.step(x0, _goal(0.2, 0.2)).tolist() == [120, 130, 140, 150]
    assert p.n_finite == 0 and p.last_cost == float("inf")


@pytest.mark.parametrize("kind", KINDS)
def test_same_seed_same_commands_other_seed_other_commands(kind: str, toy: ToyJoint) -> None:
    def commands(seed: int) -> np.ndarray:
        return np.array(_run(make_planner(_spec(kind, seed=seed), toy), toy, _goal(0.3, 0.1), 5)[1])

    assert np.array_equal(commands(3), commands(3))
    assert not np.array_equal(commands(3), commands(4))
    p = make_planner(_spec(kind, seed=5), toy)
    first = _run(p, toy, _goal(0.3, 0.1), 4)[1]
    assert np.array_equal(np.array(first), np.array(_run(p, toy, _goal(0.3, 0.1), 4)[1]))  # reset reseeds


@pytest.mark.parametrize("kind", KINDS)
def test_warm_start_shifts_by_the_elapsed_time_and_holds_the_tail(kind: str, toy: ToyJoint) -> None:
    ramp = torch.tensor([50.0, 100.0, 150.0, 200.0])[:, None].expand(4, 4)
    for control_dt, want in ((0.02, [100.0, 150.0, 200.0, 200.0]), (0.01, [75.0, 125.0, 175.0, 200.0])):
        spec = _spec(kind, horizon=4, knots=4, control_dt=control_dt)
        p = make_planner(spec, toy)
        assert p.shift(ramp)[:, 0].tolist() == pytest.approx(want)  # type: ignore[attr-defined]
        assert p.shift(ramp[None].expand(3, 4, 4))[2, :, 1].tolist() == pytest.approx(want)  # type: ignore[attr-defined]
        if kind == "nempc":
            continue  # NEMPC's state is its population (shifted by the same map, see test_nempc.py)
        # without noise the nominal only moves by the warm start: the applied inputs walk along the ramp
        quiet = make_planner({**spec, "sigma": 0.0, **({"momentum": 0.0} if kind == "cem" else {})}, toy)
        quiet.reset(default_x0())
        quiet.nominal = ramp.clone()  # type: ignore[attr-defined]
        if kind == "cem":
            quiet.kept = ramp.expand(quiet.n_keep, 4, 4).clone()  # type: ignore[attr-defined]
        u1 = quiet.step(default_x0(), _goal(0.1, 0.1))
        u2 = quiet.step(default_x0(), _goal(0.1, 0.1))
        assert u1.tolist() == [50.0] * 4 and u2.tolist() == pytest.approx([want[0]] * 4)
        assert quiet.nominal[:, 0].tolist() == pytest.approx(want)  # type: ignore[attr-defined]


@pytest.mark.parametrize("kind", KINDS)
def test_plan_elite_paths_and_flops_for_the_live_view(kind: str, toy: ToyJoint) -> None:
    p = make_planner(_spec(kind, horizon=4), toy)
    assert p.last_plan is None and p.elite_angles() is None
    x0 = default_x0()
    x0[6:] = (0.1, -0.2)
    u = p.step(x0, _goal(0.3, 0.3))
    plan = p.last_plan
    assert plan is not None
    assert plan.x.shape == (5, 8) and plan.u.shape == (4, 4)
    assert np.allclose(plan.x[0], x0, atol=1e-5)
    assert np.isfinite(plan.cost) and plan.cost == pytest.approx(p.last_cost)
    if kind != "mppi":  # MPPI applies the weighted mean; its plan is the best sample
        assert np.allclose(plan.u[0], u)
    elites = p.elite_angles(4)
    assert elites is not None and elites.shape == (4, 5, 2)
    assert np.allclose(elites[:, 0], x0[6:], atol=1e-5)
    assert p.generation_flops() is None  # the toy model has no matrix products to count
    lin = torch.nn.Linear(12, 8)

    class Net:
        dt = 0.02

        def parameters(self) -> Any:
            return lin.parameters()

        def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
            return x + lin(torch.cat([x, u], -1))

    q = make_planner(_spec(kind, horizon=4), Net())
    assert q.generation_flops() == 2 * 12 * 8 * q.rollouts_per_step() * 4


@pytest.mark.parametrize("kind", KINDS)
def test_tracks_a_target_on_the_analytical_model(kind: str) -> None:
    torch.set_num_threads(1)
    model = AnalyticalStepModel(dt_sim=0.005)  # 4 RK4 steps per model step: an exact model, cheaply
    spec = _spec(kind, horizon=3, control_dt=0.02, seed=1)
    x, us = _run(make_planner(spec, model), model, _goal(0.4, -0.3), 25)
    assert np.linalg.norm(x[6:] - [0.4, -0.3]) < 0.05
    assert all(np.all((u >= 8) & (u <= 400)) for u in us)


# ---------------------------------------------------------------------------------------------- planner specifics
def test_mppi_weights_are_a_distribution_and_nan_samples_weigh_nothing() -> None:
    model = NanAbove200()
    p = make_planner({"planner": "mppi", "samples": 256, "sigma": 60.0}, model)
    assert isinstance(p, MPPI)
    x0 = default_x0()
    x0[:4] = 180.0
    p.reset(x0)
    p.step(x0, _goal(0.8, 0.0))
    assert p.weights is not None and p._last_costs is not None
    assert float(p.weights.sum()) == pytest.approx(1.0)
    assert torch.all(p.weights[~torch.isfinite(p._last_costs)] == 0)
    assert 1.0 <= p.effective_samples <= 256
    hot = MPPI(ToyJoint(), MPPIConfig(samples=256, temperature=1e9))
    hot.step(x0, _goal(0.1, 0.0))
    assert hot.effective_samples == pytest.approx(256, rel=1e-3)  # λ → ∞: the plain mean


@pytest.mark.parametrize("target", [0.05, 0.3])
def test_mppi_adapts_its_temperature_to_the_effective_sample_size(target: float, toy: ToyJoint) -> None:
    p = MPPI(toy, MPPIConfig(samples=400, ess_target=target, knots=2, horizon=3))
    x0 = default_x0()
    p.reset(x0)
    for goal in (_goal(0.5, -0.4), _goal(-0.2, 0.1)):
        p.step(x0, goal)
        assert target * 400 / 1.5 <= p.effective_samples <= target * 400 * 1.5  # grid points 10^0.1 apart
    with pytest.raises(ValidationError, match="ess_target"):
        MPPIConfig(ess_target=0.1, control_cost=True)


def test_noise_smoothing_and_coloured_noise_keep_unit_variance() -> None:
    g = torch.Generator().manual_seed(0)
    cpu = torch.device("cpu")
    z = gaussian(g, (20000, 5, 4), cpu, smoothing=0.8)
    assert z.var(dim=(0, 2)).tolist() == pytest.approx([1.0] * 5, abs=0.05)
    corr = float((z[:, 1:] * z[:, :-1]).mean())
    assert corr == pytest.approx(0.8, abs=0.03)  # the AR(1) coefficient between neighbouring knots
    for beta in (0.0, 2.0, 4.0):
        c = colored_noise(g, (20000, 6, 4), cpu, beta)
        assert c.var(dim=(0, 2)).tolist() == pytest.approx([1.0] * 6, abs=0.06)
    lag1 = [
        float((c[:, 1:] * c[:, :-1]).mean())
        for c in (colored_noise(g, (20000, 6, 4), cpu, b) for b in (0, 3))
    ]
    assert abs(lag1[0]) < 0.05 and lag1[1] > 0.5  # red noise is smooth along the horizon


def test_cem_executes_the_best_sample_of_all_iterations(toy: ToyJoint) -> None:
    p = CEM(toy, CEMConfig(samples=40, iterations=3, horizon=3))
    x0 = default_x0()
    p.reset(x0)
    u = p.step(x0, _goal(0.3, -0.2))
    assert p.last_plan is not None and p._last_costs is not None
    assert np.allclose(p.last_plan.u[0], u)
    assert p.last_cost <= float(p._last_costs.min()) + 1e-6  # no worse than the last iteration's best


# ---------------------------------------------------------------------------------------------- pytorch_mppi
def _reference_run(seed: int, steps: int, cfg: MPPIConfig, model: ToyJoint, goal: np.ndarray) -> float:
    """pytorch_mppi's MPPI on the same model, cost (Eq. 7 via its terminal cost), bounds and warm start."""
    pytest.importorskip("pytorch_mppi")
    ref = ReferenceMPPI(model, cfg.model_copy(update={"seed": seed}))
    x = torch.as_tensor(default_x0(), dtype=torch.float32)
    ref.reset(x.numpy())
    err = 0.0
    for _ in range(steps):
        u = torch.as_tensor(ref.step(x.numpy(), goal), dtype=torch.float32)
        x = model.step(x[None], u[None])[0]
        err += float(torch.linalg.vector_norm(x[6:] - torch.as_tensor(goal[6:], dtype=torch.float32)))
    return err / steps


def _our_run(seed: int, steps: int, cfg: MPPIConfig, model: ToyJoint, goal: np.ndarray) -> float:
    p = MPPI(model, cfg.model_copy(update={"seed": seed}))
    x = torch.as_tensor(default_x0(), dtype=torch.float32)
    p.reset(x.numpy())
    err = 0.0
    for _ in range(steps):
        u = torch.as_tensor(p.step(x.numpy(), goal), dtype=torch.float32)
        x = model.step(x[None], u[None])[0]
        err += float(torch.linalg.vector_norm(x[6:] - torch.as_tensor(goal[6:], dtype=torch.float32)))
    return err / steps


@pytest.mark.parametrize("control_cost", [False, True])
def test_our_mppi_matches_pytorch_mppi_on_the_same_model_seed_and_budget(control_cost: bool) -> None:
    """Closed loop on the exact toy model, knots = horizon (pytorch_mppi's free sequence), 200 samples per step:
    the mean tracking error of ours and of pytorch_mppi agree within the seed-to-seed noise. With the original
    control cost both stall alike (λ·Uᵀ Σ⁻¹ ε on absolute pressures ≈ 200 kPa outweighs the tracking cost)."""
    pytest.importorskip("pytorch_mppi")
    model = ToyJoint()
    cfg = MPPIConfig(samples=200, horizon=5, knots=5, control_dt=0.02, sigma=15.0, temperature=1.0,
                     control_cost=control_cost)  # fmt: skip
    goal = _goal(0.4, -0.3)
    seeds = range(3)
    ours = np.array([_our_run(s, 25, cfg, model, goal) for s in seeds])
    ref = np.array([_reference_run(s, 25, cfg, model, goal) for s in seeds])
    noise = np.hypot(ours.std(ddof=1), ref.std(ddof=1)) / np.sqrt(len(seeds))
    # the same mean tracking error within 3 standard errors (+ 5 % for the noise of the noise estimate)
    assert abs(ours.mean() - ref.mean()) <= 3 * noise + 0.05 * ref.mean(), (ours, ref)
    # the same seed draws the same noise (torch's CPU generator, the same (samples, T, 4) draw per step), so
    # the two formulations agree here even run by run, up to float rounding
    assert np.allclose(ours, ref, rtol=1e-3), (ours, ref)
    with pytest.raises(ValueError, match="knots"):
        ReferenceMPPI(model, cfg.model_copy(update={"knots": 1}))
    if not control_cost:
        assert ours.mean() < 0.15 and ref.mean() < 0.15, (ours, ref)  # both actually track (from 0.5 rad)


# ---------------------------------------------------------------------------------------------- bench planner
@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--planner", "nempc,ilqr"], "--planner"),
        (["--planner", "mppi,mppi"], "--planner"),
        (["--rollouts", "2"], "--rollouts"),
        (["--knots", "9", "--horizon", "5"], "--knots"),
        (["--model", "gpt"], "--model"),
        (["--device", "tpu"], "--device"),
    ],
)
def test_bench_planner_bad_input_exits_2_naming_the_field(args: list[str], field: str) -> None:
    from typer.testing import CliRunner

    from app.cli.main import cli

    result = CliRunner().invoke(cli, ["bench", "planner", *args])
    assert result.exit_code == 2, result.output
    assert field in result.output and len(result.output.strip().splitlines()) == 1


def test_bench_planner_times_every_planner_at_one_budget_beside_pytorch_mppi(dlmpc_dir: Any) -> None:
    from typer.testing import CliRunner

    from app.cli.main import cli

    args = [
        "bench",
        "planner",
        "--rollouts",
        "40",
        "--horizon",
        "2",
        "--model",
        "surrogate",
        "--repeats",
        "1",
    ]
    result = CliRunner().invoke(cli, [*args, "--dlmpc-dir", str(dlmpc_dir), "--threads", "1", "--json"])
    assert result.exit_code == 0, result.output
    r = json.loads(result.stdout.strip().splitlines()[-1])
    has_ref = r["reference_error"] is None
    assert set(r["planners"]) == set(KINDS) | ({"pytorch_mppi", "mppi_free"} if has_ref else set())
    for kind, v in r["planners"].items():
        assert v["rollouts_per_step"] == 40 or (kind == "cem" and 30 <= v["rollouts_per_step"] <= 40)
        assert v["step_ms"] > 0 and v["rollouts_per_s"] > 0
        assert kind == "pytorch_mppi" or v["model_gflop_per_step"] > 0
    assert (r["pytorch_mppi_over_ours"] is not None) == has_ref
