"""The folded PaperNet path (core.learning.fused.FusedPaperStep): what the presets' models compute, faster.

In float64 the folded path takes the portable products and must equal the model to float64 rounding; in float32
on the CPU it takes oneDNN's packed products, checked against a float64 reference."""

from __future__ import annotations

import copy
import pickle
import threading

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from core.control import NEMPC, NEMPCConfig
from core.learning import fused as fused_mod
from core.learning.config import GuardConfig, PaperNetConfig
from core.learning.fused import FusedPaperStep, fuse_for_inference
from core.learning.networks import PaperNet, StepModel
from core.state import default_x0

ONEDNN = torch.backends.mkldnn.is_available()


def _paper(cfg: PaperNetConfig, seed: int, dtype: torch.dtype = torch.float32, std: float = 0.4) -> PaperNet:
    """A PaperNet with random weights (normal, ``std``) and normalisation statistics of the robot's scales."""
    torch.manual_seed(seed)
    net = PaperNet(cfg)
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0, std)
        net.state_mean.copy_(torch.tensor([150.0] * 4 + [0.0] * 4))
        net.state_std.copy_(torch.tensor([60.0] * 4 + [1.0, 1.0, 0.4, 0.4]))
        net.action_mean.fill_(200.0)
        net.action_std.fill_(110.0)
        net.output_std.uniform_(0.01, 3.0)
    return net.to(dtype).eval()


def _batch(n: int, seed: int, dtype: torch.dtype = torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 8, generator=g, dtype=torch.float64) * 0.5
    x[:, :4] = 8 + 392 * torch.rand(n, 4, generator=g, dtype=torch.float64)
    u = 8 + 392 * torch.rand(n, 4, generator=g, dtype=torch.float64)
    return x.to(dtype), u.to(dtype)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    rows=st.integers(1, 400),
    widths=st.tuples(st.integers(2, 40), st.integers(2, 40), st.integers(2, 40)),
    layers=st.tuples(st.integers(1, 3), st.integers(1, 3), st.integers(1, 3)),
    activation=st.sampled_from(["leaky_relu", "relu", "tanh", "elu", "silu"]),
    with_err=st.booleans(),
    angle_limit=st.sampled_from([0.3, 1.5707963267948966]),
)
def test_folded_equals_the_model_in_float64(
    seed: int,
    rows: int,
    widths: tuple[int, int, int],
    layers: tuple[int, int, int],
    activation: str,
    with_err: bool,
    angle_limit: float,
) -> None:
    """Any widths, depths and activation, N_sim alone or with N_err, guards binding or not: the step, the
    split step (input context, then the state's part) and the shared-state path are the model's step."""
    cfg = PaperNetConfig(
        x_hidden=widths[0],
        u_hidden=widths[1],
        out_hidden=widths[2],
        x_layers=layers[0],
        u_layers=layers[1],
        out_layers=layers[2],
        activation=activation,  # type: ignore[arg-type]
        negative_slope=0.05,
    )
    f64 = torch.float64
    sim = _paper(cfg, seed, f64)
    err = _paper(cfg, seed + 1, f64) if with_err else None
    model = StepModel(sim, err, guards=GuardConfig(angle_limit=angle_limit)).eval()
    folded = fuse_for_inference(model)
    assert isinstance(folded, FusedPaperStep) and folded.n_nets == (2 if with_err else 1)
    x, u = _batch(rows, seed, f64)
    want = model.step(x, u)
    scale = float(want.abs().max()) + 1.0
    got = folded.step(x, u)
    assert got.dtype == f64 and folded._pack is None  # float64: the portable products
    assert float((got - want).abs().max()) <= 1e-9 * scale
    ctx = folded.input_context(u)
    assert float((folded.step_in_context(x, ctx) - want).abs().max()) <= 1e-9 * scale
    x0 = x[:1].expand(rows, 8)  # a rollout's first state: one row for all (stride 0)
    shared = folded.step_in_context(x0, ctx)
    assert float((shared - model.step(x0.contiguous(), u)).abs().max()) <= 1e-9 * scale
    assert float(got[:, 6:].abs().max()) <= angle_limit + 1e-12


def test_a_held_input_rolls_out_like_the_model_step_by_step() -> None:
    """One input context for the whole horizon gives the model's T-step rollout under that held input."""
    cfg = PaperNetConfig(x_hidden=24, u_hidden=16, out_hidden=32)
    model = StepModel(_paper(cfg, 3, torch.float64), _paper(cfg, 4, torch.float64)).eval()
    folded = fuse_for_inference(model)
    assert isinstance(folded, FusedPaperStep)
    x, u = _batch(50, 5, torch.float64)
    ctx = folded.input_context(u)
    xa, xb = x[:1].expand(50, 8), x[:1].expand(50, 8).contiguous()
    for _ in range(6):
        xa, xb = folded.step_in_context(xa, ctx), model.step(xb, u)
        torch.testing.assert_close(xa, xb, rtol=1e-10, atol=1e-9)


def test_the_packed_float32_path_is_within_float_rounding_of_float64() -> None:
    """The presets' quick widths in float32 (oneDNN's packed products where this torch has them): as close to
    the float64 step as the model's own float32 step is, within a bound of float32 rounding of these sizes."""
    cfg = PaperNetConfig(x_hidden=128, u_hidden=128, out_hidden=256)
    sim, err = _paper(cfg, 7), _paper(cfg, 8)
    model = StepModel(sim, err).eval()
    model64 = StepModel(copy.deepcopy(sim).double(), copy.deepcopy(err).double()).eval()
    folded = fuse_for_inference(model)
    assert isinstance(folded, FusedPaperStep)
    x, u = _batch(400, 9)
    ref = model64.step(x.double(), u.double())
    e_folded = float((folded.step(x, u).double() - ref).abs().max())
    e_plain = float((model.step(x, u).double() - ref).abs().max())
    assert isinstance(folded._pack, list) == ONEDNN
    # float32 products of ≤ 256 terms over 7 layers: a few hundred units of 2⁻²⁴ of the state's scale
    scale = float(ref.abs().max())
    assert e_folded <= 2e-4 * scale and e_plain <= 2e-4 * scale
    # a defect shows: N_err left out moves the step far beyond that
    alone = FusedPaperStep([sim], dt=model.dt, guards=model.guards)
    assert float((alone.step(x, u).double() - ref).abs().max()) > 100 * e_folded


def test_two_nets_run_side_by_side_on_two_threads() -> None:
    """N_sim on the worker thread, N_err on the caller's, joined once; the same result as one after the other."""
    cfg = PaperNetConfig(x_hidden=32, u_hidden=32, out_hidden=64)
    model = StepModel(_paper(cfg, 1), _paper(cfg, 2)).eval()
    folded = fuse_for_inference(model)
    assert isinstance(folded, FusedPaperStep)
    x, u = _batch(300, 2)
    seen: list[str] = []
    apply = fused_mod._no_grad_apply

    def spy(*args: object) -> object:
        seen.append(threading.current_thread().name)
        return apply(*args)

    before = torch.get_num_threads()
    fused_mod._no_grad_apply = spy  # type: ignore[assignment]
    try:
        torch.set_num_threads(2)
        two = folded.step(x, u)
        assert len(seen) == 2 and all(s.startswith("fused-net") for s in seen)  # context, then the step
        assert torch.get_num_threads() == 2
        torch.set_num_threads(1)
        seen.clear()
        one = folded.step(x, u)
        assert not seen
    finally:
        fused_mod._no_grad_apply = apply  # type: ignore[assignment]
        torch.set_num_threads(before)
    torch.testing.assert_close(two, one, rtol=1e-5, atol=1e-4)


def test_the_packed_path_falls_back_and_survives_a_copy(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = PaperNetConfig(x_hidden=20, u_hidden=20, out_hidden=40)
    model = StepModel(_paper(cfg, 11), _paper(cfg, 12)).eval()
    x, u = _batch(100, 3)
    packed = FusedPaperStep([model.sim, model.err], dt=model.dt)
    got = packed.step(x, u)
    monkeypatch.setattr(torch.backends.mkldnn, "is_available", lambda: False)
    plain = FusedPaperStep([model.sim, model.err], dt=model.dt)
    torch.testing.assert_close(plain.step(x, u), got, rtol=1e-5, atol=1e-4)
    assert plain._pack is False  # tried once, then never again
    monkeypatch.undo()
    twin = pickle.loads(pickle.dumps(packed))
    assert twin._pack is None
    torch.testing.assert_close(twin.step(x, u), got, rtol=0, atol=0)
    with torch.autocast("cpu", dtype=torch.bfloat16):  # bfloat16 autocast: the portable products
        low = packed.step(x, u)
    assert low.dtype == torch.float32 and float((low - got).abs().max()) < 0.02 * float(got.abs().max())


def test_planners_roll_out_a_held_input_through_the_context_once_per_rollout() -> None:
    """NEMPC with one knot computes the input context once per rollout and gets the model's rollout; with
    more knots (the input changes along the horizon) it calls the step."""
    cfg = PaperNetConfig(x_hidden=24, u_hidden=24, out_hidden=48)
    model = StepModel(_paper(cfg, 21, std=0.1), _paper(cfg, 22, std=0.1)).eval()
    x0 = default_x0()
    x0[:4] = 150.0
    ncfg = NEMPCConfig(population=64, horizon=5, seed=3)
    on, off = NEMPC(model, ncfg), NEMPC(model, ncfg.model_copy(update={"fuse": False}))
    assert isinstance(on.rollout_model, FusedPaperStep) and off.rollout_model is model
    assert on._held_input
    on.reset(x0)
    off.reset(x0)
    u_seq = torch.einsum("tk,nkc->ntc", on.w_interp, on.population)
    calls: list[int] = []
    context = on.rollout_model.input_context

    def counted(u: torch.Tensor) -> list[torch.Tensor]:
        calls.append(u.shape[0])
        return context(u)

    on.rollout_model.input_context = counted  # type: ignore[method-assign]
    x_t = torch.as_tensor(x0, dtype=torch.float32)
    x_on, x_off = on._rollout(x_t, u_seq), off._rollout(x_t, u_seq)
    assert calls == [64]
    torch.testing.assert_close(x_on, x_off, rtol=1e-4, atol=1e-3)
    goal = np.zeros(8)
    goal[6:] = (0.3, -0.2)
    u_on, u_off = on.step(x0, goal), off.step(x0, goal)
    assert np.all((u_on >= 8) & (u_on <= 400)) and np.all(np.isfinite(u_off))
    knots = NEMPC(model, ncfg.model_copy(update={"knots": 3}))
    assert not knots._held_input  # the input varies along the horizon: the plain step
