"""One-step models: output guards, the evaluation metric, the hybrid analytical + N_err, batched inference."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from core.data.format import Run
from core.learning.bundle import load_bundle, save_bundle
from core.learning.config import GuardConfig, PaperNetConfig, Stage, TrainConfig
from core.learning.dlmpc import DlmpcModel
from core.learning.evaluate import evaluate_models, horizon_errors, rollout_angle_mae
from core.learning.networks import PaperNet, StepModel
from core.learning.train import train_error
from core.state import Q_LIMIT

finite = st.floats(-600, 600, allow_nan=False, width=32)


@settings(max_examples=25, deadline=None)
@given(x=arrays(np.float32, (5, 8), elements=finite), u=arrays(np.float32, (5, 4), elements=finite))
def test_guards_keep_the_predicted_state_physical(x: np.ndarray, u: np.ndarray) -> None:
    torch.manual_seed(0)
    net = PaperNet(PaperNetConfig(x_hidden=8, u_hidden=8, out_hidden=8))
    with torch.no_grad():
        net.output_std.fill_(1e4)  # wild predictions
    g = GuardConfig()
    model = StepModel(sim=net, guards=g).eval()
    xt, ut = torch.as_tensor(x), torch.as_tensor(u)
    nxt = model.step(xt, ut)
    assert (nxt[:, :4] >= g.pressure_min).all() and (nxt[:, :4] <= g.pressure_max).all()
    assert (nxt[:, 6:].abs() <= Q_LIMIT + 1e-6).all()
    torch.testing.assert_close(xt + model(xt, ut), nxt, rtol=0, atol=1e-3)
    off = model.with_guards(False)
    torch.testing.assert_close(off.step(xt, ut), xt + net(xt, ut))


def test_rollout_angle_mae_scores_against_the_true_angles(
    paper_sim: DlmpcModel, paper_rig: DlmpcModel
) -> None:
    from core.learning.data import standin_runs

    noisy = standin_runs(paper_sim, 2, 6.0, seed=3, noise={"q": 0.05})
    # the model that made the runs, from the true states, against the true angles: no error at all
    assert rollout_angle_mae(paper_sim, noisy, 2.0) == pytest.approx(0.0, abs=1e-5)
    # against the measured (noisy) angles the same model is off by about the noise
    measured = rollout_angle_mae(paper_sim, noisy, 2.0, truth=False)
    assert 0.02 < measured < 0.08
    assert rollout_angle_mae(paper_rig, noisy, 2.0) > 0.05


def test_horizon_errors_grow_from_the_first_step(paper_sim: DlmpcModel, rig_runs: list[Run]) -> None:
    err = horizon_errors(paper_sim, rig_runs, 50)
    assert err.shape == (50, 8)
    assert err[-1, 6:].mean() > err[0, 6:].mean()


def test_evaluate_models_writes_summary_and_figures(
    tmp_path: Path, paper_sim: DlmpcModel, paper_rig: DlmpcModel, rig_runs: list[Run]
) -> None:
    summary = evaluate_models({"N_sim": paper_sim, "combined": paper_rig}, {"steps": rig_runs}, tmp_path)
    s = summary["steps"]
    assert s["combined"]["angle_mae_2s"] < 0.5 * s["N_sim"]["angle_mae_2s"]
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    for name in ("horizon_steps.png", "trajectory_steps.png"):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"
        assert (tmp_path / name).stat().st_size > 10_000


def test_step_is_batched_over_a_population(paper_sim: DlmpcModel) -> None:
    model = StepModel(sim=copy.deepcopy(paper_sim.sim)).eval()
    torch.manual_seed(0)
    x = torch.rand(1500, 8) * 100
    u = torch.rand(1500, 4) * 392 + 8
    y = model.step(x, u)
    assert y.shape == (1500, 8) and y.dtype == torch.float32 and not y.requires_grad
    # one member alone gives the same next state (up to float32 summation order in the GEMM)
    torch.testing.assert_close(y[7:8], model.step(x[7:8], u[7:8]), rtol=1e-5, atol=1e-3)


def test_hybrid_on_the_analytical_model_trains_and_reloads(tmp_path: Path, rig_runs: list[Run]) -> None:
    physics = pytest.importorskip("core.physics.model")
    analytical = physics.AnalyticalStepModel()
    short = [Run(r.t[:150], r.u[:150], r.x[:150], r.x_true[:150], r.name) for r in rig_runs]  # type: ignore[index]
    cfg = TrainConfig(
        net=PaperNetConfig(x_hidden=16, u_hidden=16, out_hidden=16),
        stages=(Stage(horizon=2, epochs=1),),
        batch_size=32,
        windows_per_epoch=32,
        val_windows=16,
        zero_init_output=True,
        final_eval=False,
    )
    res = train_error(short, analytical, preset=cfg, seed=0)
    assert res.model.kind == "hybrid"
    assert res.metadata["base"]["params"] == analytical.params.model_dump(mode="json")
    save_bundle(res.model, tmp_path / "h", res.metadata)
    loaded = load_bundle(tmp_path / "h")
    x = torch.as_tensor(short[0].x[:8], dtype=torch.float32)
    u = torch.as_tensor(short[0].u[:8], dtype=torch.float32)
    torch.testing.assert_close(loaded.step(x, u), res.model.step(x, u))
    # N_err learned something on top of the physics: the hybrid differs from the analytical model alone
    assert not torch.allclose(res.model.step(x, u), analytical.step(x, u))
