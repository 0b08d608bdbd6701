"""The state-history input (issue 4, req. 6b): windows, training, bundles, StepModel, NEMPC, LearnedPlant.

The window of a history-k model is the k − 1 states before the current one at the model's dt, oldest first.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch

from core.control.config import NEMPCConfig
from core.control.nempc import NEMPC
from core.data.format import Run
from core.learning.bundle import load_bundle, read_metadata, save_bundle
from core.learning.config import (
    ERROR_PRESETS,
    GuardConfig,
    PaperNetConfig,
    Stage,
    TrainConfig,
    resolve_config,
)
from core.learning.data import WindowSet, split_runs
from core.learning.dlmpc import DlmpcModel
from core.learning.evaluate import windows_with_past
from core.learning.networks import PaperNet, StepModel, rollout, rollout_step, set_normalisation
from core.learning.plant import LearnedPlant
from core.learning.train import fit, normalisation_stats, train_error
from core.state import DT_MODEL

TINY_NET = PaperNetConfig(x_hidden=16, u_hidden=16, out_hidden=32)


def _indexed_run(n: int, name: str, offset: float = 0.0) -> Run:
    """A 50 Hz run whose state slot 0 is the sample index (+ offset), so every state says where it came from."""
    x = np.zeros((n, 8))
    x[:, 0] = np.arange(n) + offset
    x[:, 1:4] = 200.0
    return Run(np.arange(n) * DT_MODEL, np.full((n, 4), 200.0), x, x.copy(), name)


def _net(cfg: PaperNetConfig, seed: int = 0) -> PaperNet:
    torch.manual_seed(seed)
    net = PaperNet(cfg)
    stats = {
        "state_mean": np.array([200.0] * 4 + [0.0] * 4),
        "state_std": np.array([50.0] * 4 + [1.0] * 2 + [0.3] * 2),
        "action_mean": np.full(4, 200.0),
        "action_std": np.full(4, 100.0),
        "output_std": np.array([5.0] * 4 + [0.5] * 2 + [0.02] * 2),
    }
    set_normalisation(net, stats)
    return net.eval()


def _states(b: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    p = 8 + 392 * torch.rand(b, 4, generator=g)
    return torch.cat([p, torch.randn(b, 2, generator=g), 0.5 * torch.randn(b, 2, generator=g)], -1)


# ---------------------------------------------------------------------------------------------- windows
def test_history_windows_stay_inside_their_series_in_order() -> None:
    runs = [_indexed_run(40, "a"), _indexed_run(25, "b", offset=1000.0)]
    # block split: each piece is its own series; no window's past may reach into another block or run
    sp = split_runs(runs, 0.4, mode="blocks", seed=3, blocks_per_run=3)
    for pieces in (sp.train, sp.val):
        ws = WindowSet(pieces)
        k, n = 3, 4
        idx = ws.starts(n, 1, history=k)
        x, _ = ws.batch(idx, n)
        past = ws.past(idx, k)
        assert past.shape == (len(idx), k - 1, 8)
        seq = torch.cat([past[:, :, 0], x[:, :, 0]], 1)  # oldest first, then x_0..x_n
        assert torch.all(seq[:, 1:] - seq[:, :-1] == 1)  # consecutive samples of one run, none from another
        # every piece contributes exactly len - n - (k - 1) windows: the first k − 1 samples are history only
        assert len(idx) == sum(len(p.t) - n - (k - 1) for p in pieces if len(p.t) > n + k - 1)
        # the oldest past slot of every window is one of its own piece's samples, never a piece's last k − 1
        own = {(int(p.x[0, 0]), int(p.x[-1, 0])) for p in pieces}
        for first, window_end in zip(seq[:, 0].long().tolist(), seq[:, -1].long().tolist(), strict=True):
            assert any(lo <= first and window_end <= hi for lo, hi in own)
        with pytest.raises(ValueError, match="history"):
            ws.past(ws.starts(n, 1, history=1)[:1], k)  # a start with no room for its past is refused
    # evaluation windows: the same starts for every k, the run's first state where the past is missing
    x0, _, _, past = windows_with_past(runs, 10, 3, stride=5)
    x0_1, _, _, _ = windows_with_past(runs, 10, 1, stride=5)
    torch.testing.assert_close(x0, x0_1)
    assert past[0, :, 0].tolist() == [0.0, 0.0] and past[1, :, 0].tolist() == [3.0, 4.0]


# ---------------------------------------------------------------------------------------------- training
def _zigzag_runs() -> list[Run]:
    """Runs where the angle follows 0, a, 0, −a, 0, a, …: at q = 0 the next change is +a after −a and −a after
    +a, so the one-step map of (x_t, u_t) alone is not a function and only the previous state decides."""
    runs = []
    for i, a in enumerate((0.3, 0.5)):
        n = 120
        q = np.array([0.0, a, 0.0, -a] * (n // 4))
        x = np.zeros((n, 8))
        x[:, :4] = 200.0
        x[:, 6] = q
        runs.append(Run(np.arange(n) * DT_MODEL, np.full((n, 4), 200.0), x, x.copy(), f"zigzag{i}"))
    return runs


def test_a_history_net_fits_dynamics_that_a_one_state_net_provably_cannot() -> None:
    runs = _zigzag_runs()
    n_roll = 4
    cfg = TrainConfig(
        net=TINY_NET,
        guards=GuardConfig(enabled=False),
        stages=(Stage(horizon=n_roll, epochs=150),),
        lr=3e-3,
        batch_size=64,
        val_windows=64,
        patience=150,
        cosine_weight=0.0,
    )
    # the provable floor of any k = 1 model on the scored one-step predictions: a function of (x_t, u_t) alone
    # predicts one next angle per distinct (x_t, u_t); the best such value under L1 is the group's median
    ws = WindowSet(runs)
    idx = ws.starts(1, 1, history=3)
    xb, ub = ws.batch(idx, 1)
    keys = [tuple(r) for r in torch.cat([xb[:, 0], ub[:, 0]], -1).tolist()]
    nxt = xb[:, 1, 6].numpy()
    groups: dict[tuple[float, ...], list[int]] = {}
    for i, key in enumerate(keys):
        groups.setdefault(key, []).append(i)
    floor = sum(np.abs(nxt[g] - np.median(nxt[g])).sum() for g in groups.values()) / len(nxt)
    assert floor > 0.1  # rad: at q = 0 the successors ±a cannot both be met
    errors = {}
    for k in (1, 3):
        torch.manual_seed(0)
        net = PaperNet(TINY_NET.model_copy(update={"history": k}))
        set_normalisation(net, normalisation_stats(ws))
        model = StepModel(sim=net, guards=cfg.guards)
        fit(model, list(net.parameters()), ws, ws, cfg, np.random.default_rng(0), torch.device("cpu"), None)
        # score one-step predictions over every sample that has its 2 predecessors (inference path)
        pred = rollout_step(model.eval(), xb[:, 0], ub, ws.past(idx, 3))
        errors[k] = float((pred[:, 0, 6] - xb[:, 1, 6]).abs().mean())
        if k == 3:  # and the multi-step rollout (predictions shifted into the window) follows the zigzag
            idx8 = ws.starts(8, 1, history=3)
            x8, u8 = ws.batch(idx8, 8)
            roll = rollout_step(model, x8[:, 0], u8, ws.past(idx8, 3))
            assert float((roll[..., 6] - x8[:, 1:, 6]).abs().max()) < 0.05
    assert errors[1] >= floor - 1e-6  # bounded below, whatever the training
    assert errors[1] > 0.5 * float(np.abs(nxt - nxt.mean()).mean())  # and it is not a small number
    assert errors[3] < 0.1 * floor


def test_gradient_reaches_history_err_through_later_sim_calls(paper_sim: DlmpcModel) -> None:
    torch.manual_seed(0)
    err = PaperNet(TINY_NET.model_copy(update={"history": 3}))
    model = StepModel(
        sim=copy.deepcopy(paper_sim.sim), err=err, guards=GuardConfig(enabled=False), freeze_base=True
    )
    model.train()
    assert model.history == 3 and model.sim is not None
    x0 = torch.tensor([[200.0, 100.0, 300.0, 150.0, 0.0, 0.0, 0.2, -0.1]])
    past0 = torch.stack([x0 + 0.05, x0 + 0.02], 1)  # (1, 2, 8), oldest first
    u = torch.tensor([[[350.0, 50.0, 100.0, 300.0]] * 2])

    def grads(cut: bool) -> torch.Tensor:
        err.zero_grad()
        x1 = x0 + model(x0, u[:, 0], past0)
        past1 = torch.cat([past0[:, 1:], x0[:, None]], 1)
        assert model.sim is not None
        sim_in = x1.detach() if cut else x1
        x2 = x1 + model.sim(sim_in, u[:, 1]) + err(x1, u[:, 1], past1)
        x2[..., 6:].sum().backward()
        return torch.cat([p.grad.flatten() for p in err.parameters() if p.grad is not None])

    full, cut = grads(False), grads(True)
    assert full.abs().sum() > 0
    assert (full - cut).abs().max() > 1e-4 * full.abs().max()
    err.zero_grad()
    rollout(model, x0, u, past0)[:, -1, 6:].sum().backward()
    own = torch.cat([p.grad.flatten() for p in err.parameters() if p.grad is not None])
    torch.testing.assert_close(own, full)
    assert all(p.grad is None for p in model.sim.parameters())  # N_sim stays frozen


# ---------------------------------------------------------------------------------------------- models
def test_step_with_no_past_is_the_current_state_repeated(paper_sim: DlmpcModel) -> None:
    err = _net(TINY_NET.model_copy(update={"history": 3}), seed=1)
    torch.nn.init.normal_(err.last_layer.weight, std=0.5)
    # N_sim is the public net (k = 1, its forward takes no past): each net gets only what it needs
    model = StepModel(sim=copy.deepcopy(paper_sim.sim), err=err).eval()
    assert model.history == 3
    x = _states(16, 0)
    u = 8 + 392 * torch.rand(16, 4, generator=torch.Generator().manual_seed(1))
    rep = x[:, None].expand(16, 2, 8)
    torch.testing.assert_close(model.step(x, u), model.step(x, u, rep), rtol=0, atol=0)
    other = model.step(x, u, rep + torch.tensor([5.0, -5, 5, -5, 0.5, -0.5, 0.1, -0.1]))
    assert (other - model.step(x, u)).abs().max() > 1e-3  # the past is used
    # a longer past than needed: the last k − 1 slots count
    longer = torch.cat([torch.zeros(16, 3, 8), rep], 1)
    torch.testing.assert_close(model.step(x, u, longer), model.step(x, u), rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"net\.history"):
        resolve_config("smoke", ERROR_PRESETS, {"net": {"arch": "public"}, "history": 3})


def test_history_bundle_round_trip(rig_runs: list[Run], paper_sim: DlmpcModel, tmp_path: Path) -> None:
    res = train_error(rig_runs, paper_sim, preset="smoke", seed=0, state_history=3)
    assert res.model.history == 3 and res.model.sim is not None
    assert res.config.net.history == 3  # type: ignore[union-attr]
    path = save_bundle(res.model, f"{tmp_path}/h3", res.metadata)
    meta = read_metadata(path)
    assert meta["state_history"] == 3 and meta["architecture"]["err"]["history"] == 3
    assert meta["train_config"]["net"]["history"] == 3
    back = load_bundle(path)
    assert isinstance(back, StepModel) and back.history == 3
    x = _states(32, 5)
    u = 8 + 392 * torch.rand(32, 6, 4, generator=torch.Generator().manual_seed(6))
    past = torch.stack([_states(32, 7), _states(32, 8)], 1)
    torch.testing.assert_close(
        rollout_step(back, x, u, past), rollout_step(res.model, x, u, past), rtol=0, atol=0
    )


# ---------------------------------------------------------------------------------------------- NEMPC, plant
def _history_model(k: int) -> StepModel:
    err = _net(TINY_NET.model_copy(update={"history": k}), seed=2)
    torch.nn.init.normal_(err.last_layer.weight, std=0.5)
    return StepModel(sim=_net(TINY_NET, seed=3), err=err).eval()


def test_nempc_passes_measurements_spaced_at_the_model_dt() -> None:
    model = _history_model(3)
    cfg = NEMPCConfig(population=32, horizon=4, control_dt=0.01, fuse=False)
    ctl = NEMPC(model, cfg)
    goal = np.array([0, 0, 0, 0, 0, 0, 0.3, -0.2])
    meas = [_states(1, 20 + i)[0].numpy() for i in range(6)]

    def check(i: int, past_idx: list[int]) -> None:
        ctl.step(meas[i], goal)
        plan = ctl.last_plan
        assert plan is not None
        x0 = torch.as_tensor(meas[i], dtype=torch.float32)[None]
        past = torch.stack([torch.as_tensor(meas[j], dtype=torch.float32) for j in past_idx])[None]
        expect = rollout_step(model, x0, torch.as_tensor(plan.u, dtype=torch.float32)[None], past)[0]
        np.testing.assert_allclose(plan.x[1:], expect.double().numpy(), rtol=1e-5, atol=1e-5)
        wrong = rollout_step(model, x0, torch.as_tensor(plan.u, dtype=torch.float32)[None])[0]
        if len(set(past_idx)) > 1 or past_idx[0] != i:
            assert np.abs(plan.x[1:] - wrong.double().numpy()).max() > 1e-4

    check(0, [0, 0])  # right after reset: the first measurement stands for the missing ones
    check(1, [0, 0])  # t − 0.04 s and t − 0.02 s are both before the start
    check(2, [0, 0])
    check(3, [0, 1])
    check(4, [0, 2])  # every second measurement at control_dt = 0.01 s: the model's 0.02 s
    check(5, [1, 3])
    ctl.reset()
    check(5, [5, 5])  # reset clears the buffer
    with pytest.raises(ValueError, match="control_dt"):
        NEMPC(model, cfg.model_copy(update={"control_dt": 0.015}))


def test_nempc_with_a_one_state_model_is_unchanged(paper_sim: DlmpcModel) -> None:
    """A k = 1 model gets step(x, u) only (the paper's DlmpcModel takes no past) and the plan is exactly the
    model's own rollout; the applied inputs do not depend on the history machinery."""
    cfg = NEMPCConfig(population=48, horizon=5, control_dt=0.01, fuse=False, seed=3)
    model = StepModel(sim=copy.deepcopy(paper_sim.sim), guards=GuardConfig(enabled=False)).eval()
    a, b = NEMPC(paper_sim, cfg), NEMPC(model, cfg)
    assert a.history == b.history == 1
    goal = np.array([0, 0, 0, 0, 0, 0, 0.4, 0.1])
    x = np.array([200.0, 100.0, 300.0, 150.0, 0.0, 0.0, 0.2, -0.1])
    for _ in range(4):
        ua, ub = a.step(x, goal), b.step(x, goal)
        np.testing.assert_array_equal(ua, ub)
        plan = b.last_plan
        assert plan is not None
        x0 = torch.as_tensor(x, dtype=torch.float32)
        own = rollout_step(model, x0[None], torch.as_tensor(plan.u, dtype=torch.float32)[None])[0]
        np.testing.assert_allclose(plan.x[1:], own.double().numpy(), rtol=1e-5, atol=1e-5)
        # the population's rollout is bit for bit the plain rollout of model.step (no history path)
        u_seq = torch.einsum("tk,nkc->ntc", b.w_interp, b.population)
        torch.testing.assert_close(
            b._rollout(x0, u_seq)[:, 1:], rollout_step(model, x0.expand(48, 8), u_seq), rtol=0, atol=0
        )
        x = plan.x[1]


def test_learned_plant_keeps_its_own_window() -> None:
    model = _history_model(3)
    plant = LearnedPlant(model)
    x0 = np.array([150.0, 250.0, 120.0, 300.0, 0.0, 0.0, 0.1, -0.1])
    plant.reset(x0)
    u = np.array([300.0, 60.0, 250.0, 90.0])
    for _ in range(3):
        plant.step(u, 2 * DT_MODEL)  # two model steps per call: the window carries over between calls
    ut = torch.as_tensor(u, dtype=torch.float32).expand(1, 6, 4)
    expect = rollout_step(model, torch.as_tensor(x0, dtype=torch.float32)[None], ut)[0]  # past: x0 at rest
    np.testing.assert_allclose(plant.ground_truth(), expect[-1].double().numpy(), rtol=1e-5, atol=1e-4)
    one = rollout_step(model, torch.as_tensor(x0, dtype=torch.float32)[None], ut[:, :2])[0, -1]
    plant.reset(x0)
    plant.step(u, 2 * DT_MODEL)
    np.testing.assert_allclose(plant.ground_truth(), one.double().numpy(), rtol=1e-5, atol=1e-4)


def test_cli_history_switch_is_validated(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from app.cli.main import cli

    for cmd in (["error", "--base", "analytical"], ["surrogate"]):
        r = CliRunner().invoke(
            cli, ["train", *cmd, "--dataset", str(tmp_path), "--out", str(tmp_path / "b"), "--history", "11"]
        )
        assert r.exit_code == 2 and "--history" in r.output
