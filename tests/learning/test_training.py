"""Training: overfitting, determinism, N_err on a frozen N_sim, the gradient through the rollout, progress."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from core.data.format import Run
from core.learning.config import GuardConfig, PaperNetConfig, Stage, TrainConfig
from core.learning.data import WindowSet
from core.learning.dlmpc import DlmpcModel
from core.learning.networks import PaperNet, StepModel, rollout, set_normalisation
from core.learning.train import fit, normalisation_stats, rollout_loss, train_error, train_surrogate
from core.progress import ProgressEvent

TINY = TrainConfig(
    name="tiny",
    net=PaperNetConfig(x_hidden=32, u_hidden=32, out_hidden=64),
    stages=(Stage(horizon=3, epochs=2), Stage(horizon=6, epochs=2)),
    lr=2e-3,
    batch_size=64,
    windows_per_epoch=192,
    val_windows=64,
    patience=2,
)


def _state(m: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in m.state_dict().items()}


def test_network_overfits_a_tiny_dataset(sim_runs: list[Run]) -> None:
    """Two 4 s pieces, trained and validated on the same windows: the rollout loss falls to a small part of its start."""
    tiny = [Run(r.t[:200], r.u[:200], r.x[:200], None, r.name) for r in sim_runs[:2]]
    cfg = TINY.model_copy(
        update={
            "stages": (Stage(horizon=5, epochs=80),),
            "windows_per_epoch": None,
            "lr": 3e-3,
            "patience": 80,
        }
    )
    ws = WindowSet(tiny)
    torch.manual_seed(0)
    net = PaperNet(cfg.net)
    set_normalisation(net, normalisation_stats(ws))
    model = StepModel(sim=net)
    x, u = ws.batch(ws.starts(5), 5)
    with torch.no_grad():
        start = float(rollout_loss(rollout(model.eval(), x[:, 0], u), x, model.loss_scale))
    history, _ = fit(
        model, list(net.parameters()), ws, ws, cfg, np.random.default_rng(0), torch.device("cpu"), None
    )
    with torch.no_grad():
        final = float(rollout_loss(rollout(model.eval(), x[:, 0], u), x, model.loss_scale))
    assert final < 0.15 * start
    assert history[-1]["loss"] < 0.25 * history[0]["loss"]


def test_training_is_deterministic_under_a_seed(sim_runs: list[Run]) -> None:
    a = train_surrogate(sim_runs, preset=TINY, seed=3)
    b = train_surrogate(sim_runs, preset=TINY, seed=3)
    c = train_surrogate(sim_runs, preset=TINY, seed=4)
    sa, sb, sc = _state(a.model), _state(b.model), _state(c.model)
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert [h["val_loss"] for h in a.history] == [h["val_loss"] for h in b.history]
    assert any(not torch.equal(sa[k], sc[k]) for k in sa)


def test_error_training_changes_only_the_error_net(sim_runs: list[Run], rig_runs: list[Run]) -> None:
    base = train_surrogate(sim_runs, preset=TINY, seed=0).model
    before = _state(base.sim)  # type: ignore[arg-type]
    res = train_error(rig_runs, base, preset=TINY.model_copy(update={"zero_init_output": True}), seed=0)
    model = res.model
    assert model.kind == "combined"
    assert model.sim is not None and model.err is not None
    after = _state(model.sim)
    assert all(torch.equal(before[k], after[k]) for k in before)
    # the caller's base model is untouched too (the combined model froze a copy)
    assert all(p.requires_grad for p in base.sim.parameters())  # type: ignore[union-attr]
    # zero-initialised output layer: N_err's weights moved away from zero
    assert float(model.err.n_out[-1].weight.detach().abs().sum()) > 0  # type: ignore[index]
    assert res.metrics["base_val_angle_mae_2s"] > 0


def test_frozen_surrogate_stays_in_eval_mode_and_takes_no_gradient(paper_sim: DlmpcModel) -> None:
    err = PaperNet(PaperNetConfig(x_hidden=16, u_hidden=16, out_hidden=16, dropout=0.5))
    model = StepModel(sim=copy.deepcopy(paper_sim.sim), err=err, freeze_base=True)
    model.train()
    assert model.sim is not None and not model.sim.training
    assert err.training
    assert not any(p.requires_grad for p in model.sim.parameters())


def test_rollout_gradient_reaches_the_error_net_through_later_surrogate_calls(paper_sim: DlmpcModel) -> None:
    """d x̂_2 / dθ_err has a part through N_sim(x̂_1): cutting that path changes the gradient."""
    torch.manual_seed(0)
    err = PaperNet(PaperNetConfig(x_hidden=16, u_hidden=16, out_hidden=16))
    model = StepModel(
        sim=copy.deepcopy(paper_sim.sim), err=err, guards=GuardConfig(enabled=False), freeze_base=True
    )
    model.train()
    x0 = torch.tensor([[200.0, 100.0, 300.0, 150.0, 0.0, 0.0, 0.2, -0.1]])
    u = torch.tensor([[[350.0, 50.0, 100.0, 300.0]] * 2])

    def grads(cut: bool) -> torch.Tensor:
        err.zero_grad()
        x1 = x0 + model(x0, u[:, 0])
        assert model.sim is not None
        sim_in = x1.detach() if cut else x1
        x2 = x1 + model.sim(sim_in, u[:, 1]) + err(x1, u[:, 1])
        x2[..., 6:].sum().backward()
        return torch.cat([p.grad.flatten() for p in err.parameters() if p.grad is not None])

    full, cut = grads(False), grads(True)
    assert full.abs().sum() > 0
    assert (full - cut).abs().max() > 1e-4 * full.abs().max()
    # and the model's own rollout gives the full gradient
    err.zero_grad()
    rollout(model, x0, u)[:, -1, 6:].sum().backward()
    own = torch.cat([p.grad.flatten() for p in err.parameters() if p.grad is not None])
    torch.testing.assert_close(own, full)


def test_progress_reports_epochs_losses_and_eta(sim_runs: list[Run]) -> None:
    events: list[ProgressEvent] = []
    res = train_surrogate(sim_runs, preset="smoke", seed=0, progress=events.append)
    fractions = [e.fraction for e in events]
    assert fractions == sorted(fractions)
    assert fractions[-1] == pytest.approx(1.0)
    assert any("val_loss" in e.metrics for e in events)
    assert all({"step"} <= set(e.metrics) for e in events)
    assert any(e.eta_s is not None for e in events)
    validated = [e for e in events if "validated" in e.message]
    assert len(res.history) == len(validated)
    # per-step losses, with the horizon they belong to
    assert [e.metrics["horizon"] for e in validated] == [h["horizon"] for h in res.history]
    assert [e.metrics["val_loss"] for e in validated] == pytest.approx([h["val_loss"] for h in res.history])


def test_normalisation_statistics_live_in_the_model(sim_runs: list[Run]) -> None:
    res = train_surrogate(sim_runs, preset=TINY, seed=0)
    state = res.model.state_dict()
    ws = WindowSet(sim_runs)
    stats = normalisation_stats(ws)
    assert {"sim.state_mean", "sim.state_std", "sim.action_mean", "sim.action_std", "sim.output_std"} <= set(
        state
    )
    # taken from the training runs only, so near but not equal to the whole set's
    assert np.allclose(state["sim.state_mean"].numpy(), stats["state_mean"], rtol=0.3, atol=30)
    assert float(state["sim.output_std"][0]) > 1.0  # kPa per 0.02 s, not the unit default


def test_public_architecture_trains_too(sim_runs: list[Run]) -> None:
    res = train_surrogate(sim_runs, preset=TINY, seed=0, overrides={"net": {"arch": "public", "hidden": 32}})
    assert res.config.net.arch == "public"
    assert res.metadata["train_config"]["net"] == {"arch": "public", "hidden": 32, "dropout": 0.0}
    assert np.isfinite(res.metrics["val_angle_mae_2s"])


def test_error_net_on_the_papers_published_surrogate(sim_runs: list[Run], paper_sim: DlmpcModel) -> None:
    res = train_error(sim_runs, paper_sim, preset=TINY, seed=0)
    assert res.model.kind == "combined"
    assert res.model.sim is not paper_sim.sim  # a frozen copy
    assert all(
        torch.equal(a, b) for a, b in zip(res.model.sim.parameters(), paper_sim.sim.parameters(), strict=True)
    )  # type: ignore[union-attr]


def test_error_training_refuses_a_base_that_has_an_error_net(
    sim_runs: list[Run], paper_rig: DlmpcModel
) -> None:
    with pytest.raises(ValueError, match="already has an error network"):
        train_error(sim_runs, paper_rig, preset=TINY, seed=0)
