"""The fused inference path (core.learning.fused) computes what the models it replaces compute."""

from __future__ import annotations

import copy
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.nn import functional as F

from core.control import NEMPC, NEMPCConfig
from core.learning.config import GuardConfig, PaperNetConfig
from core.learning.dlmpc import DlmpcModel, PublicNet, load_dlmpc
from core.learning.fused import FusedPublicStep, SideBySideStep, fuse_for_inference
from core.learning.networks import PaperNet, StepModel
from core.physics.model import AnalyticalStepModel
from core.state import default_x0


def _random_public(seed: int, hidden: int = 37) -> PublicNet:
    torch.manual_seed(seed)
    net = PublicNet(hidden=hidden)
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0, 0.3)
        net.state_mean.normal_(0, 50)
        net.state_std.uniform_(0.5, 80)
        net.action_mean.uniform_(100, 300)
        net.action_std.uniform_(20, 120)
        net.output_mean.normal_(0, 0.1)
        net.output_std.uniform_(0.01, 3)
    return net.eval()


def _batch(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 8, generator=g) * 0.5
    x[:, :4] = 8 + 392 * torch.rand(n, 4, generator=g)
    u = 8 + 392 * torch.rand(n, 4, generator=g)
    return x, u


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    rows=st.integers(1, 1300),
    hidden=st.integers(3, 70),
    pad_to=st.sampled_from([1, 8, 64]),
    chunk=st.sampled_from([0, 1, 97, 512]),
    with_err=st.booleans(),
    packed=st.sampled_from([None, False]),
    kernel=st.sampled_from(["auto", "onednn", "mm"]),
)
def test_fused_equals_the_nets_it_replaces(
    seed: int,
    rows: int,
    hidden: int,
    pad_to: int,
    chunk: int,
    with_err: bool,
    packed: bool | None,
    kernel: str,
) -> None:
    sim = _random_public(seed, hidden)
    err = _random_public(seed + 1, hidden) if with_err else None
    model = DlmpcModel(sim, err).eval()
    fused = FusedPublicStep(
        [sim] + ([err] if err else []),
        dt=0.02,
        pad_to=pad_to,
        chunk_rows=chunk,
        packed=packed,
        hidden_kernel=kernel,
    )
    x, u = _batch(rows, seed)
    want = model.step(x, u)
    got = fused.step(x, u)
    assert got.shape == (rows, 8)
    assert isinstance(fused._pack, list) == (packed is None and ONEDNN)  # the path this case took
    if isinstance(fused._pack, list):  # the hidden kernel that ran: the one asked for, or one of the two
        assert fused.kernel_chosen == kernel if kernel != "auto" else fused.kernel_chosen in ("onednn", "mm")
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-3)
    if pad_to > 1:
        assert fused.hidden % pad_to == 0 and fused.hidden >= hidden


#: Whether this torch has oneDNN (the packed CPU path); without it the portable path runs everywhere.
ONEDNN = torch.backends.mkldnn.is_available()

#: float32 unit roundoff.
U32 = 2.0**-24


def _gamma(k: int) -> float:
    """γ_k = k·u/(1 − k·u): the relative error bound of k float32 roundings (a sum of k terms), Higham §3.1."""
    return k * U32 / (1 - k * U32)


def _plain_bound(model64: DlmpcModel, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Per-element bound (B, 8) on |float32 DlmpcModel.step − exact| from float rounding alone: each product of k
    terms errs by at most γ_k·(|W|·|h| + |b|), an input error passes through |W| (LeakyReLU is 1-Lipschitz),
    normalisation, scaling and the sums add one rounding each. Magnitudes from the float64 model ``model64``."""
    nets = [model64.sim] + ([model64.err] if model64.err is not None else [])
    err, dx = torch.zeros_like(x), torch.zeros_like(x)
    for net in nets:
        z = torch.cat([u, x], -1)
        mean = torch.cat([net.action_mean, net.state_mean])
        std = torch.cat([net.action_std, net.state_std])
        zt = (z - mean) / std
        e = _gamma(2) * zt.abs()  # a subtraction and a division
        lin1, lin2 = net.linear[0], net.hidden[0][1]  # type: ignore[index]
        assert isinstance(lin1, torch.nn.Linear) and isinstance(lin2, torch.nn.Linear)
        w1, b1, w2, b2, w3, b3 = lin1.weight, lin1.bias, lin2.weight, lin2.bias, net.out.weight, net.out.bias
        a1 = zt @ w1.T + b1
        e = e @ w1.abs().T + _gamma(w1.shape[1] + 1) * (zt.abs() @ w1.abs().T + b1.abs())
        h1 = F.leaky_relu(a1, 0.01)
        e = e + U32 * a1.abs()
        a2 = h1 @ w2.T + b2
        e = e @ w2.abs().T + _gamma(w2.shape[1] + 1) * (h1.abs() @ w2.abs().T + b2.abs())
        h2 = F.leaky_relu(a2, 0.01)
        e = e + U32 * a2.abs()
        o = h2 @ w3.T + b3
        e = e @ w3.abs().T + _gamma(w3.shape[1] + 1) * (h2.abs() @ w3.abs().T + b3.abs())
        err = (
            err
            + e * net.output_std * (1 + U32)
            + _gamma(2) * (o.abs() * net.output_std + net.output_mean.abs())
        )
        dx = dx + o * net.output_std + net.output_mean
    return err + U32 * (len(nets) - 1) * dx.abs() + U32 * (x + dx).abs()


def _fused_bound(fused: FusedPublicStep, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """The same bound (B, 8) for the fused path: its three products (13, H', N·H' terms), the float64-folded
    weights' own rounding to float32 (one more term each) and the final + x."""
    w1, w2, w3 = fused.w1.double(), fused.w2.double(), fused.w3.double()
    hp, n = fused.hidden, fused.n_nets
    z = torch.cat([u, x, torch.ones(x.shape[0], 1, dtype=x.dtype)], -1)
    a1 = z @ w1
    e1 = _gamma(z.shape[1] + 1) * (z.abs() @ w1.abs())
    h1 = F.leaky_relu(a1, 0.01)
    e1 = e1 + U32 * a1.abs()
    err, out = torch.zeros_like(x), torch.zeros_like(x)
    for i in range(n):
        blk = slice(i * hp, (i + 1) * hp)
        a2 = h1[:, blk] @ w2[i]
        e2 = e1[:, blk] @ w2[i].abs() + _gamma(hp + 1) * (h1[:, blk].abs() @ w2[i].abs())
        h2 = F.leaky_relu(a2, 0.01)
        e2 = e2 + U32 * a2.abs()
        err = err + e2 @ w3[i].abs() + _gamma(n * hp + 2) * (h2.abs() @ w3[i].abs())
        out = out + h2 @ w3[i]
    return err + U32 * (out + x).abs()


def test_the_paper_networks_fused_match_within_float_rounding(dlmpc_dir: Path) -> None:
    """Fused and unfused float32 steps both lie within the float-rounding bound of their sizes (products of 13,
    505–512 and 1024 terms, the magnitudes of their weights and activations) of the float64 step: whatever the
    kernels' summation order, blocking or FMA, and however loaded the machine. A fusion defect (a lost bias, a
    wrong fold or pad) moves the step by far more."""
    model = load_dlmpc(dlmpc_dir, with_error=True)
    fused = fuse_for_inference(model)
    assert isinstance(fused, FusedPublicStep) and fused.n_nets == 2 and fused.hidden == 512
    x, u = _batch(1500, 0)
    model64 = load_dlmpc(dlmpc_dir, with_error=True, dtype=torch.float64)
    x64, u64 = x.double(), u.double()
    ref = model64.step(x64, u64)
    slack = 1e-9  # the float64 reference's own rounding, far below
    e_fused = (fused.step(x, u).double() - ref).abs()
    assert isinstance(fused._pack, list) == ONEDNN  # the packed oneDNN path where this torch has it
    other_kernel = {"onednn": "mm", "mm": "onednn"}.get(fused.kernel_chosen or "", "mm")
    fused_other = FusedPublicStep([model.sim, model.err], dt=model.dt, hidden_kernel=other_kernel)
    e_other = (fused_other.step(x, u).double() - ref).abs()  # the hidden kernel "auto" did not pick
    assert bool((e_other <= _fused_bound(fused_other, x64, u64) + slack).all())
    portable = FusedPublicStep([model.sim, model.err], dt=model.dt, packed=False)
    e_portable = (portable.step(x, u).double() - ref).abs()
    assert portable._pack is None
    e_plain = (model.step(x, u).double() - ref).abs()
    b_fused, b_plain = _fused_bound(fused, x64, u64), _plain_bound(model64, x64, u64)
    assert bool((e_fused <= b_fused + slack).all()), float((e_fused - b_fused).max())
    assert bool((e_portable <= b_fused + slack).all()), float((e_portable - b_fused).max())
    assert bool((e_plain <= b_plain + slack).all()), float((e_plain - b_plain).max())
    # the bound says something: below 0.2 % of the state's scale (pressures ≤ 400 kPa, angles ≤ 2 rad)
    assert float(b_fused[:, :4].max()) < 1.0 and float(b_fused[:, 4:].max()) < 0.1
    # and a defect shows: the error network's output left out moves the step far beyond it
    alone = FusedPublicStep([model.sim], dt=model.dt)
    assert bool(((alone.step(x, u).double() - ref).abs() > b_fused).any())


def test_guards_are_applied_like_the_step_model() -> None:
    sim, err = _random_public(1), _random_public(2)
    guards = GuardConfig(enabled=True, pressure_min=0.0, pressure_max=500.0, angle_limit=0.3)
    model = StepModel(sim, err, guards=guards).eval()
    fused = fuse_for_inference(model)
    assert fused is not None and fused.guards is not None
    x, u = _batch(300, 3)
    want, got = model.step(x, u), fused.step(x, u)
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-3)
    assert got[:, 6:].abs().max() <= 0.3 + 1e-6


def test_fusion_applies_only_where_it_is_exact() -> None:
    sim = _random_public(0)
    assert fuse_for_inference(AnalyticalStepModel()) is None
    assert fuse_for_inference(StepModel(analytical=AnalyticalStepModel(), err=_random_public(1))) is None
    paper_hist = PaperNet(PaperNetConfig(x_hidden=8, u_hidden=8, out_hidden=8, history=2))
    assert fuse_for_inference(StepModel(paper_hist).eval()) is None  # a state-history model: as it is
    assert fuse_for_inference(DlmpcModel(sim, _random_public(1, hidden=12)).eval()) is None  # two widths
    training = DlmpcModel(_random_public(3), None)
    training.sim.train()  # dropout on: not the inference function
    assert fuse_for_inference(training) is None
    assert fuse_for_inference(DlmpcModel(sim, None).eval()) is not None


def test_nempc_rolls_out_fused_by_default_and_costs_agree(dlmpc_dir: Path) -> None:
    model = load_dlmpc(dlmpc_dir, with_error=True)
    cfg = NEMPCConfig(population=256, horizon=5, seed=4)
    on, off = NEMPC(model, cfg), NEMPC(model, cfg.model_copy(update={"fuse": False}))
    assert isinstance(on.rollout_model, FusedPublicStep) and off.rollout_model is model
    x0 = default_x0()
    x0[:4] = 150.0
    on.reset(x0)
    off.reset(x0)
    assert torch.equal(on.population, off.population)  # the same seeded draws
    u_seq = torch.einsum("tk,nkc->ntc", on.w_interp, on.population)
    x_on = on._rollout(torch.as_tensor(x0, dtype=torch.float32), u_seq)
    x_off = off._rollout(torch.as_tensor(x0, dtype=torch.float32), u_seq)
    torch.testing.assert_close(x_on, x_off, rtol=1e-4, atol=1e-3)
    # FLOP are counted on the model itself, not the padded fused path
    assert on.generation_flops() == off.generation_flops()
    goal = np.zeros(8)
    goal[6:] = (0.3, -0.2)
    u_on, u_off = on.step(x0, goal), off.step(x0, goal)
    assert np.all((u_on >= 8) & (u_on <= 400)) and np.all((u_off >= 8) & (u_off <= 400))


def test_the_fused_path_runs_under_bfloat16_autocast(dlmpc_dir: Path) -> None:
    """NEMPC's precision="bfloat16" runs the rollout model under autocast: the fused path must follow it."""
    model = load_dlmpc(dlmpc_dir, with_error=True)
    fused = fuse_for_inference(model)
    assert fused is not None
    x, u = _batch(1000, 5)
    with torch.autocast(device_type="cpu", dtype=torch.bfloat16):
        got = fused.step(x, u)
        want = model.step(x, u)
    assert got.dtype == torch.float32 and torch.isfinite(got).all()
    # bfloat16 products: a few parts in a thousand of the state's scale (pressures up to 400 kPa)
    assert float((got - want.float()).abs().max()) < 0.02 * float(want.abs().max())
    ctrl = NEMPC(model, NEMPCConfig(population=128, precision="bfloat16"))
    assert isinstance(ctrl.rollout_model, FusedPublicStep)
    x0 = default_x0()
    goal = np.zeros(8)
    goal[6:] = (0.2, 0.1)
    assert np.all(np.isfinite(ctrl.step(x0, goal)))


def test_the_packed_path_falls_back_cleanly_and_survives_a_copy(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without oneDNN (or where its self-check fails) the portable path runs, with the same result; a fused model
    that has packed its weights can still be pickled and copied (the packed weights are made again on use)."""
    sim, err = _random_public(5, hidden=40), _random_public(6, hidden=40)
    x, u = _batch(200, 7)
    packed = FusedPublicStep([sim, err], dt=0.02)
    got = packed.step(x, u)
    monkeypatch.setattr(torch.backends.mkldnn, "is_available", lambda: False)
    plain = FusedPublicStep([sim, err], dt=0.02)
    want = plain.step(x, u)
    assert plain._pack is False  # tried once, then never again
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-4)
    monkeypatch.undo()
    twin = pickle.loads(pickle.dumps(packed))
    assert twin._pack is None
    torch.testing.assert_close(twin.step(x, u), got, rtol=0, atol=0)
    assert copy.deepcopy(packed).step(x, u).shape == (200, 8)
    # bfloat16 autocast and gradients take the portable path
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert packed.step(x, u).dtype == torch.float32
    xg = x.clone().requires_grad_(True)
    assert packed.delta(xg, u).requires_grad


class ThreadSpy:
    """A toy one-step model (dt 0.02 s) recording torch's intra-op threads at each step."""

    dt = 0.02

    def __init__(self) -> None:
        self.threads: list[int] = []

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        self.threads.append(torch.get_num_threads())
        return torch.cat([u, x[:, 4:] + 0.001 * (u[:, :4] - 200)], -1)


def test_a_step_runs_its_bookkeeping_serially_and_the_model_on_every_thread() -> None:
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        x0, goal = default_x0(), np.zeros(8)
        goal[6:] = (0.2, -0.1)
        cfg = NEMPCConfig(population=64, horizon=3, seed=1)
        spy, plain_spy = ThreadSpy(), ThreadSpy()
        fast, plain = NEMPC(spy, cfg), NEMPC(plain_spy, cfg)
        plain.serial_bookkeeping = False  # type: ignore[attr-defined]
        seen: list[int] = []
        cost = fast._cost

        def counted(*args: torch.Tensor) -> torch.Tensor:
            seen.append(torch.get_num_threads())
            return cost(*args)

        fast._cost = counted  # type: ignore[method-assign,assignment]
        for _ in range(3):
            np.testing.assert_allclose(fast.step(x0, goal), plain.step(x0, goal), rtol=1e-6)
        assert spy.threads == [2] * 9 and plain_spy.threads == [2] * 9  # the model: every thread
        assert seen == [1] * 3  # the cost (like the genetic operators): one thread
        assert torch.get_num_threads() == 2  # and the caller's setting is back after each step
    finally:
        torch.set_num_threads(before)


def test_two_nets_side_by_side_equal_one_after_the_other(monkeypatch: pytest.MonkeyPatch) -> None:
    """On two threads the packed path runs N_sim and N_err side by side (the second on the worker thread); on one
    thread one after the other: the same Δx within float rounding, and the caller's thread count kept."""
    from core.learning import fused as fused_mod

    sim, err = _random_public(8, hidden=64), _random_public(9, hidden=64)
    fused = FusedPublicStep([sim, err], dt=0.02)
    x, u = _batch(300, 2)
    before = torch.get_num_threads()
    seen: list[str] = []
    chain = fused_mod._net_chain

    def spy(*args: object) -> torch.Tensor:
        import threading

        seen.append(threading.current_thread().name)
        return chain(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(fused_mod, "_net_chain", spy)
    try:
        torch.set_num_threads(2)
        fused.step(x, u)  # packs the weights (and checks them once)
        seen.clear()
        side = fused.step(x, u)
        assert torch.get_num_threads() == 2
        assert len(seen) == 2 and sum(n.startswith("fused-net") for n in seen) == 1
        torch.set_num_threads(1)
        fused.step(x, u)  # the hidden kernel is chosen once per thread count ("auto" times both)
        seen.clear()
        serial = fused.step(x, u)
        assert len(seen) == 2 and not any(n.startswith("fused-net") for n in seen)
    finally:
        torch.set_num_threads(before)
    torch.testing.assert_close(side, serial, rtol=1e-5, atol=1e-4)
    assert isinstance(fused._pack, list) == ONEDNN
    # a forked child does not inherit the worker thread: it makes its own
    worker = fused_mod._net_worker()
    monkeypatch.setattr(fused_mod.os, "getpid", lambda: -1)
    assert fused_mod._net_worker() is not worker


def test_a_mixed_pair_runs_its_two_nets_side_by_side() -> None:
    """A combined model of a PaperNet and a PublicNet (no folded path of its own): N_sim on the worker thread,
    N_err on the caller's (two threads), the model's own step on one; the same next state within float rounding,
    no gradient, the guards applied; not for a history model or dropout on."""
    from core.learning import fused as fused_mod

    torch.manual_seed(0)
    cfg = PaperNetConfig(x_hidden=32, u_hidden=32, out_hidden=64)
    model = StepModel(PaperNet(cfg), _random_public(3, hidden=20), guards=GuardConfig(angle_limit=0.5)).eval()
    side = fuse_for_inference(model)
    assert isinstance(side, SideBySideStep) and side.dt == model.dt
    x, u = _batch(200, 4)
    x[:5, 6:] = 3.0  # beyond the angle guard
    seen: list[str] = []
    call = fused_mod._no_grad_call

    def spy(net: object, *args: torch.Tensor) -> torch.Tensor:
        import threading

        seen.append(threading.current_thread().name)
        out = call(net, *args)
        assert not out.requires_grad
        return out

    before = torch.get_num_threads()
    fused_mod._no_grad_call = spy  # type: ignore[assignment]
    try:
        torch.set_num_threads(2)
        got = side.step(x, u)
        assert torch.get_num_threads() == 2 and len(seen) == 1 and seen[0].startswith("fused-net")
        torch.set_num_threads(1)
        seen.clear()
        one = side.step(x, u)
        assert not seen  # one thread: the model's own step
    finally:
        fused_mod._no_grad_call = call  # type: ignore[assignment]
        torch.set_num_threads(before)
    want = model.step(x, u)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(one, want, rtol=0, atol=0)
    assert float(got[:5, 6:].abs().max()) <= 0.5
    hist = StepModel(PaperNet(cfg.model_copy(update={"history": 3})), PaperNet(cfg)).eval()
    assert fuse_for_inference(hist) is None
    assert fuse_for_inference(StepModel(PaperNet(cfg), PaperNet(cfg)).train()) is None
    nempc = NEMPC(model, NEMPCConfig(population=16, horizon=3, seed=0))
    assert isinstance(nempc.rollout_model, SideBySideStep)


def test_the_hidden_kernel_is_checked_and_auto_keeps_its_choice() -> None:
    """A hidden kernel that is not one of auto / onednn / mm is refused by name; "auto" picks one of the two and
    the same one for every later model of that shape in the process (one process, one rounding)."""
    sim, err = _random_public(3, 40), _random_public(4, 40)
    with pytest.raises(ValueError, match="hidden_kernel"):
        FusedPublicStep([sim, err], dt=0.02, hidden_kernel="blas")
    x, u = _batch(300, 5)
    first = FusedPublicStep([sim, err], dt=0.02)
    a = first.step(x, u)
    if not isinstance(first._pack, list):
        pytest.skip("no oneDNN in this torch: the portable path has no kernel to choose")
    again = FusedPublicStep([sim, err], dt=0.02)
    b = again.step(x, u)
    assert first.kernel_chosen in ("onednn", "mm") and again.kernel_chosen == first.kernel_chosen
    assert torch.equal(a, b)  # the same kernel: bit for bit the same step


def test_a_run_records_the_rollout_model_and_its_kernel() -> None:
    """What ran is recorded: the experiment's meta names the planner's rollout model (the fused path) and the
    kernel its packed products took (None where none was chosen: no oneDNN, or a model without a choice)."""
    from core.experiments.references import StepReference
    from core.experiments.runner import run_closed_loop
    from core.physics.params import JointParams
    from core.plants.analytical import AnalyticalPlant

    sim, err = _random_public(21, 40), _random_public(22, 40)
    nempc = NEMPC(DlmpcModel(sim, err).eval(), NEMPCConfig(population=64, horizon=3, seed=0))
    res = run_closed_loop(
        AnalyticalPlant(JointParams()), nempc, StepReference([[0.2, -0.1]], hold_s=0.06), duration_s=0.06
    )
    rec = res.meta["rollout_model"]
    assert rec["kind"] == type(nempc.rollout_model).__name__ == "FusedPublicStep"
    assert rec["kernel"] == nempc.rollout_model.kernel_chosen
    assert rec["kernel"] in (("onednn", "mm") if isinstance(nempc.rollout_model._pack, list) else (None,))
    plain = NEMPC(AnalyticalStepModel(JointParams()), NEMPCConfig(population=16, horizon=3, seed=0))
    res = run_closed_loop(AnalyticalPlant(JointParams()), plain, StepReference([[0.2, -0.1]], hold_s=0.04),
                          duration_s=0.04)  # fmt: skip
    assert res.meta["rollout_model"] == {"kind": "AnalyticalStepModel", "kernel": None}
