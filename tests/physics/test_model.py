"""The analytical model: M, C, g against an independent quadrature oracle, and the identities of Eq. 4."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.func import jacfwd, jvp

from core.physics.model import (
    AnalyticalStepModel,
    JointKernel,
    coriolis_matrix,
    derivative,
    gravity_torque,
    mass_matrix,
    rk4_step,
    static_equilibrium,
)
from core.physics.params import JointParams
from core.physics.series import PHI_SWITCH, smooth_functions
from tests.physics import oracle

F64 = torch.float64


def _q(u: float, v: float) -> torch.Tensor:
    return torch.tensor([u, v], dtype=F64)


# bend angles: tiny (|q| < 1e-4), moderate, around the series switch and near π/2
tiny = st.tuples(st.floats(-1e-4, 1e-4), st.floats(-1e-4, 1e-4)).filter(lambda t: math.hypot(*t) < 1e-4)
polar = st.tuples(st.floats(0.0, 1.75), st.floats(0.0, 2 * math.pi)).map(
    lambda t: (t[0] * math.cos(t[1]), t[0] * math.sin(t[1]))
)
near_half_pi = st.tuples(st.floats(math.pi / 2 - 0.05, 2.3), st.floats(0.0, 2 * math.pi)).map(
    lambda t: (t[0] * math.cos(t[1]), t[0] * math.sin(t[1]))
)
angles = st.one_of(tiny, polar, near_half_pi)


@settings(max_examples=40, deadline=None)
@given(angles)
def test_mass_matrix_equals_quadrature_and_is_spd(uv: tuple[float, float]) -> None:
    q = _q(*uv)
    m = mass_matrix(q)
    ref = oracle.mass_matrix(q)
    assert float((m - m.T).abs().max()) <= 1e-15 * float(m.abs().max())
    assert bool((torch.linalg.eigvalsh(m) > 0).all())
    rel = (m - ref).abs().max() / ref.abs().max()
    assert rel <= 1e-10, f"q={uv}: rel {rel:.2e}"


@pytest.mark.parametrize("uv", [(0.35, 0.1), (0.9, -0.6), (1.1, 1.05), (-1.6, 0.3), (2.2, -0.4)])
def test_closed_form_branch_equals_quadrature(uv: tuple[float, float]) -> None:
    ker = JointKernel(JointParams(), phi_switch=0.3)  # force the closed form down to 0.3 rad
    q = _q(*uv)
    ref = oracle.mass_matrix(q)
    assert float((ker.mass_matrix(q) - ref).abs().max() / ref.abs().max()) <= 1e-10
    qd = _q(3.0, -5.0)
    dm = jacfwd(oracle.mass_matrix)(q)
    c_ref = 0.5 * (
        torch.einsum("ijk,k->ij", dm, qd)
        + torch.einsum("ikj,k->ij", dm, qd)
        - torch.einsum("jki,k->ij", dm, qd)
    )
    scale = float(ref.abs().max() * (qd * qd).sum())
    assert float((ker.coriolis_matrix(q, qd) @ qd - c_ref @ qd).abs().max()) <= 1e-9 * scale


def test_mass_matrix_at_zero_is_the_documented_value() -> None:
    m = mass_matrix(torch.zeros(2, dtype=F64))
    assert torch.allclose(m, 0.0086767 * torch.eye(2, dtype=F64), rtol=1e-4)
    assert JointParams().mass_at_zero() == pytest.approx(float(m[0, 0]), rel=1e-14)


@settings(max_examples=25, deadline=None)
@given(angles, st.tuples(st.floats(-20, 20), st.floats(-20, 20)))
def test_mdot_minus_2c_is_skew_symmetric(uv: tuple[float, float], w: tuple[float, float]) -> None:
    q, qd = _q(*uv), _q(*w)
    _, mdot = jvp(mass_matrix, (q,), (qd,))
    n = mdot - 2 * coriolis_matrix(q, qd)
    scale = float(mdot.abs().max() + coriolis_matrix(q, qd).abs().max() + 1e-30)
    assert float((n + n.T).abs().max()) <= 1e-11 * scale


@pytest.mark.parametrize("uv", [(3e-5, -2e-5), (0.02, 0.01), (0.7, -0.4), (1.1, 1.05)])
def test_coriolis_equals_christoffel_symbols_of_the_quadrature(uv: tuple[float, float]) -> None:
    q, qd = _q(*uv), _q(3.0, -5.0)
    dm = jacfwd(oracle.mass_matrix)(q)  # (2, 2, 2): ∂M_ij/∂q_k
    c_ref = 0.5 * (
        torch.einsum("ijk,k->ij", dm, qd)
        + torch.einsum("ikj,k->ij", dm, qd)
        - torch.einsum("jki,k->ij", dm, qd)
    )
    c = coriolis_matrix(q, qd)
    cqd, cqd_ref = c @ qd, c_ref @ qd
    scale = float(oracle.mass_matrix(q).abs().max() * (qd * qd).sum())
    assert float((cqd - cqd_ref).abs().max()) <= 1e-9 * scale * max(1.0, float(q.norm()))


@pytest.mark.parametrize("gdir", [(0.0, 0.0, -1.0), (1.0, 0.0, 0.0), (0.0, -0.6, 0.8)])
@pytest.mark.parametrize("uv", [(2e-5, 1e-5), (0.4, -0.9), (1.2, 0.6)])
def test_gravity_is_the_gradient_of_the_quadrature_potential(
    gdir: tuple[float, float, float], uv: tuple[float, float]
) -> None:
    params = JointParams(gravity_dir=gdir)
    q = _q(*uv)
    ref = torch.func.grad(lambda qq: oracle.potential(qq, params.gravity_dir))(q)
    g = gravity_torque(q, params)
    assert torch.allclose(g, ref, rtol=1e-9, atol=1e-12)


def test_upright_gravity_destabilises_with_effective_stiffness() -> None:
    p = JointParams()
    q = _q(1e-3, 0.0)
    g = gravity_torque(q, p)
    assert float(g[0]) == pytest.approx(-p.m * p.g0 * p.h / 12 * 1e-3, rel=1e-5)


def test_series_and_closed_form_agree_across_the_switch() -> None:
    for dtype, tol in ((torch.float64, 1e-11), (torch.float32, 2e-4)):
        phi = PHI_SWITCH[dtype]
        s = torch.tensor([(phi * 0.999) ** 2, (phi * 1.001) ** 2], dtype=dtype)
        ser = smooth_functions(s.double(), 0.21, 0.16, phi_switch=10.0)
        closed = smooth_functions(s, 0.21, 0.16, phi_switch=1e-3).double()
        assert float(((ser - closed).abs() / ser.abs().clamp(min=1e-3)).max()) < tol


def _free_params() -> JointParams:
    return JointParams(k_d=0.0, k_prs=0.0, g0=0.0)


def test_energy_is_conserved_without_damping_pressure_and_gravity() -> None:
    ker = JointKernel(_free_params())
    x = np.array([0.0, 0.0, 0.0, 0.0, 3.0, -2.0, 0.6, -0.4])
    e0 = float(ker.energy(x))
    u = np.zeros(4)
    worst = 0.0
    for _ in range(4000):  # 2 s at 0.5 ms (RK4's drift at 1 ms, ω ≈ 64 rad/s, is ≈2e-6)
        x = ker.rk4_step(x, u, 5e-4)
        worst = max(worst, abs(float(ker.energy(x)) - e0) / e0)
    assert worst <= 1e-6
    assert abs(x[6]) + abs(x[7]) > 0.1  # it really moved


def test_energy_decays_with_damping() -> None:
    ker = JointKernel(JointParams(k_prs=0.0, g0=0.0))
    x = np.array([0.0, 0.0, 0.0, 0.0, 3.0, -2.0, 0.6, -0.4])
    e0 = float(ker.energy(x))
    for _ in range(200):
        x = ker.rk4_step(x, np.zeros(4), 1e-3)
    assert float(ker.energy(x)) < 0.5 * e0


def test_static_equilibrium_matches_closed_form() -> None:
    # without gravity q = c Δp / k exactly
    p0 = JointParams(g0=0.0)
    pr = np.array([300.0, 100.0, 50.0, 250.0])
    q = static_equilibrium(pr, p0)
    assert np.allclose(q, [p0.k_prs * 200 / p0.k_s, -p0.k_prs * 200 / p0.k_s], rtol=1e-12)
    # with gravity the inverse map is closed form: Δp = (k q* + g(q*)) / c; the plant settles at q*
    p = JointParams()
    qs = np.array([0.9, -0.5])
    dp = (p.k_s * qs + gravity_torque(qs, p)) / p.k_prs
    pr = np.array([200 + dp[0] / 2, 200 - dp[0] / 2, 200 + dp[1] / 2, 200 - dp[1] / 2])
    assert np.allclose(static_equilibrium(pr, p), qs, atol=1e-10)
    x = np.concatenate([pr, [0.0, 0.0, 0.0, 0.0]])
    ker = JointKernel(p)
    for _ in range(3000):
        x = ker.rk4_step(x, pr, 1e-3)
    assert np.allclose(x[6:], qs, atol=1e-8)
    assert np.allclose(x[4:6], 0.0, atol=1e-6)


def test_pressure_step_has_time_constant_one_over_alpha() -> None:
    p = JointParams(alpha=20.0)
    x = np.array([8.0, 8.0, 8.0, 8.0, 0.0, 0.0, 0.0, 0.0])
    u = np.array([400.0, 8.0, 208.0, 8.0])
    traj = [x]
    for _ in range(200):
        traj.append(rk4_step(traj[-1], u, 1e-3, p))
    pr = np.array(traj)[:, :4]
    frac = (pr[:, [0, 2]] - 8.0) / (u[[0, 2]] - 8.0)
    t = np.arange(201) * 1e-3
    t63 = [float(np.interp(1 - math.exp(-1), frac[:, i], t)) for i in range(2)]
    assert t63 == pytest.approx([1 / 20, 1 / 20], abs=2e-5)
    assert np.allclose(frac[50], 1 - math.exp(-1), atol=1e-9)


def test_batched_equals_unbatched() -> None:
    rng = np.random.default_rng(1)
    x = np.concatenate(
        [rng.uniform(8, 400, (3, 5, 4)), rng.normal(0, 5, (3, 5, 2)), rng.uniform(-1.6, 1.6, (3, 5, 2))], -1
    )
    x[0, 0, 6:] = [1e-6, 0.0]
    u = rng.uniform(8, 400, (3, 5, 4))
    xt, ut = torch.tensor(x), torch.tensor(u)
    batched = derivative(xt, ut)
    for i in range(3):
        for j in range(5):
            single = derivative(xt[i, j], ut[i, j])
            assert torch.equal(batched[i, j], single) or torch.allclose(
                batched[i, j], single, rtol=1e-14, atol=1e-12
            )
    # numpy and torch give the same numbers
    assert np.allclose(derivative(x, u), batched.numpy(), rtol=1e-13, atol=1e-10)


def test_float32_within_tolerance_of_float64() -> None:
    rng = np.random.default_rng(2)
    x = np.concatenate([rng.uniform(8, 400, (64, 4)), np.zeros((64, 2)), rng.uniform(-1.5, 1.5, (64, 2))], -1)
    x[:8, 6:] = rng.uniform(-1e-4, 1e-4, (8, 2))
    u = rng.uniform(8, 400, (64, 4))
    m64 = mass_matrix(torch.tensor(x[:, 6:]))
    m32 = mass_matrix(torch.tensor(x[:, 6:], dtype=torch.float32))
    assert m32.dtype == torch.float32
    assert float(((m32.double() - m64).abs() / m64.abs().amax((-1, -2), keepdim=True)).max()) < 2e-6
    model = AnalyticalStepModel()
    y64, y32 = torch.tensor(x), torch.tensor(x, dtype=torch.float32)
    ut64, ut32 = torch.tensor(u), torch.tensor(u, dtype=torch.float32)
    for _ in range(25):  # 0.5 s
        y64, y32 = model.step(y64, ut64), model.step(y32, ut32)
    assert y32.dtype == torch.float32
    assert float((y32.double() - y64)[:, 6:].abs().max()) < 1e-4
    assert float((y32.double() - y64)[:, :4].abs().max()) < 1e-2


def test_step_model_clamps_and_matches_rk4() -> None:
    model = AnalyticalStepModel()
    assert model.dt == 0.02
    x = torch.tensor([[100.0, 50.0, 8.0, 8.0, 0.0, 0.0, 0.1, 0.0]], dtype=F64)
    y = model.step(x, torch.tensor([[900.0, -5.0, float("nan"), 200.0]], dtype=F64))
    ref = x.clone()
    uc = torch.tensor([[400.0, 8.0, 8.0, 200.0]], dtype=F64)
    for _ in range(20):
        ref = rk4_step(ref, uc, 1e-3)
    assert torch.allclose(y, ref, rtol=0, atol=1e-12)
    dx = model(x.requires_grad_(), uc)
    dx[0, 6].backward()
    assert x.grad is not None and float(x.grad.abs().sum()) > 0
    # gradients are finite exactly at the straight configuration (the series has no singularity)
    x0 = torch.tensor([[8.0, 8.0, 8.0, 8.0, 0.0, 0.0, 0.0, 0.0]], dtype=F64, requires_grad=True)
    model(x0, uc)[0, 4:8].sum().backward()
    assert x0.grad is not None and bool(torch.isfinite(x0.grad).all()) and float(x0.grad[0, 0]) > 0
