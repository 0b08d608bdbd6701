"""The analytical joint model (the paper's Eq. 1–4), batched over any leading dimensions.

    M(q) q̈ + C(q, q̇) q̇ + g(q) = K_prs p − K_d q̇ − K_s q,    ṗ = α (p_ref − p)

with M = B(s) I + G(s) q qᵀ (s = |q|², closed form plus small-angle series, see :mod:`core.physics.series`),
C in Christoffel form, g = ∂V/∂q for the configured mounting. State ``x: (..., 8)`` =
``[p1..p4 kPa, u̇, v̇ rad/s, u, v rad]``, input ``u: (..., 4)`` commanded pressures (kPa).

The functions take torch tensors (any float dtype and device) or numpy arrays (float64); the result follows
the input. :class:`AnalyticalStepModel` is the 50 Hz one-step model the learning and control code use.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import torch
from torch import nn

from core.physics.params import JointParams
from core.physics.series import FUNCS, N_TERMS, PHI_SWITCH, _closed_form, coefficient_matrix
from core.state import DT_MODEL, DT_SIM, clamp_pressure

_IDX = {name: i for i, name in enumerate(FUNCS)}


class JointKernel:
    """Precomputed constants of one parameter set; evaluates M, C, g and the state derivative.

    Coefficient tensors are cached per (dtype, device), so repeated calls create no tensors but the results.
    """

    def __init__(self, params: JointParams, phi_switch: float | None = None) -> None:
        self.params = params
        self.phi_switch = phi_switch
        self.m = params.m
        self.h = params.h
        self.r = params.r
        self.mgh = params.m * params.g0 * params.h
        self.gdir = params.gravity_dir
        self.upright = params.upright
        self.c = params.k_prs
        self.k = params.k_s
        self.d = params.k_d
        self.alpha = params.alpha
        self._coef_np = np.ascontiguousarray(
            coefficient_matrix(params.h, params.r)[::-1]
        )  # lowest power first
        self._pow_np = np.arange(N_TERMS, dtype=np.float64)
        self._coef: dict[tuple[torch.dtype, torch.device], torch.Tensor] = {}

    def _coefficients(self, s: Any) -> Any:
        if not isinstance(s, torch.Tensor):
            return self._coef_np
        key = (s.dtype, s.device)
        co = self._coef.get(key)
        if co is None:
            co = torch.as_tensor(self._coef_np, dtype=s.dtype, device=s.device)
            self._coef[key] = co
        return co

    def functions(self, s: Any) -> Any:
        """FUNCS at s (..., ) → (..., 9); series below the switch angle, closed form above.

        numpy: the series as powers of s times the coefficient matrix (two operations instead of a Horner loop:
        per-operation overhead dominates at these sizes; no cancellation for φ ≤ 2). torch: Horner (autograd-safe).
        """
        is_torch = isinstance(s, torch.Tensor)
        xp: Any = torch if is_torch else np
        phi_sw = self.phi_switch or (PHI_SWITCH[s.dtype] if is_torch else PHI_SWITCH[torch.float64])
        s_sw = phi_sw * phi_sw
        coef = self._coefficients(s)
        se = s[..., None]
        if is_torch:  # Horner: gradient-safe at s = 0 (d/ds s⁰ would be 0·∞ through a power)
            acc = coef[N_TERMS - 1] * se + coef[N_TERMS - 2]
            for k in range(N_TERMS - 3, -1, -1):
                acc = acc * se + coef[k]
        else:
            acc = (se**self._pow_np) @ coef
        # Skip the closed form when every bend is small (CPU only: on CUDA the test would synchronise).
        if (not is_torch or s.device.type == "cpu") and bool((s < s_sw).all()):
            return acc
        phi = xp.sqrt(s.clip(min=s_sw))
        closed = xp.stack(_closed_form(phi, self.h, self.r, xp), -1)
        return xp.where(se < s_sw, acc, closed)

    # --- the terms of the equation of motion -------------------------------------------------------
    def mass_matrix(self, q: Any) -> Any:
        """M(q): (..., 2) → (..., 2, 2) kg·m²."""
        f = self.functions((q * q).sum(-1))
        b = self.m * f[..., _IDX["Bm"]]
        g = self.m * f[..., _IDX["Gm"]]
        xp: Any = torch if isinstance(q, torch.Tensor) else np
        eye = xp.eye(2, dtype=q.dtype) if xp is np else torch.eye(2, dtype=q.dtype, device=q.device)
        return b[..., None, None] * eye + g[..., None, None] * q[..., :, None] * q[..., None, :]

    def coriolis_matrix(self, q: Any, qd: Any) -> Any:
        """C(q, q̇) (Christoffel form): (..., 2), (..., 2) → (..., 2, 2) kg·m²/s.

        C_ij = B'(q·q̇) δ_ij + G'(q·q̇) q_i q_j + B' q̇_i q_j + (G − B') q_i q̇_j   (' = d/ds).
        """
        f = self.functions((q * q).sum(-1))
        bs = self.m * f[..., _IDX["Bs"]]
        g = self.m * f[..., _IDX["Gm"]]
        gs = self.m * f[..., _IDX["Gs"]]
        qq = (q * qd).sum(-1)
        xp: Any = torch if isinstance(q, torch.Tensor) else np
        eye = xp.eye(2, dtype=q.dtype) if xp is np else torch.eye(2, dtype=q.dtype, device=q.device)
        outer_qq = q[..., :, None] * q[..., None, :]
        return (
            (bs * qq)[..., None, None] * eye
            + (gs * qq)[..., None, None] * outer_qq
            + bs[..., None, None] * qd[..., :, None] * q[..., None, :]
            + (g - bs)[..., None, None] * q[..., :, None] * qd[..., None, :]
        )

    def _gravity(self, q: Any, f: Any) -> Any:
        u, v = q[..., 0], q[..., 1]
        es = f[..., _IDX["Es"]]
        if self.upright:
            return (2 * self.mgh) * es[..., None] * q
        nx, ny, nz = self.gdir
        ff = f[..., _IDX["F"]]
        fs = f[..., _IDX["Fs"]]
        gu = -self.mgh * (nx * v * fs * 2 * u - ny * (ff + 2 * u * u * fs) + nz * 2 * u * es)
        gv = -self.mgh * (nx * (ff + 2 * v * v * fs) - ny * 2 * u * v * fs + nz * 2 * v * es)
        xp: Any = torch if isinstance(q, torch.Tensor) else np
        return xp.stack([gu, gv], -1)

    def gravity(self, q: Any) -> Any:
        """g(q) = ∂V/∂q (N·m): (..., 2) → (..., 2)."""
        return self._gravity(q, self.functions((q * q).sum(-1)))

    def potential(self, q: Any) -> Any:
        """Gravitational potential V(q) (J), zero at the base: (..., 2) → (...)."""
        f = self.functions((q * q).sum(-1))
        nx, ny, nz = self.gdir
        u, v = q[..., 0], q[..., 1]
        ff = f[..., _IDX["F"]]
        return -self.mgh * (nx * v * ff - ny * u * ff + nz * f[..., _IDX["E"]])

    def accel(self, p: Any, qd: Any, q: Any) -> Any:
        """q̈ (rad/s²) from pressures p (..., 4) kPa, velocities and angles (..., 2)."""
        s = (q * q).sum(-1)
        f = self.functions(s)
        b = self.m * f[..., _IDX["Bm"]]
        bs = self.m * f[..., _IDX["Bs"]]
        g = self.m * f[..., _IDX["Gm"]]
        gs = self.m * f[..., _IDX["Gs"]]
        qq = (q * qd).sum(-1)
        vv = (qd * qd).sum(-1)
        dp = p[..., 0::2] - p[..., 1::2]  # (p1 − p2, p3 − p4)
        cqd = (2 * bs * qq)[..., None] * qd + (gs * qq * qq + (g - bs) * vv)[..., None] * q
        tau = self.c * dp - self.d * qd - self.k * q - cqd - self._gravity(q, f)
        # Sherman–Morrison: (B I + G q qᵀ)⁻¹ y = (y − G q (q·y)/(B + G s)) / B
        qy = (q * tau).sum(-1)
        return (tau - (g * qy / (b + g * s))[..., None] * q) / b[..., None]

    def derivative(self, x: Any, u: Any) -> Any:
        """ẋ = f(x, u): (..., 8), (..., 4) → (..., 8). The command is used as given (no clamping)."""
        p, qd, q = x[..., 0:4], x[..., 4:6], x[..., 6:8]
        qdd = self.accel(p, qd, q)
        xp: Any = torch if isinstance(x, torch.Tensor) else np
        return (
            xp.concatenate([self.alpha * (u - p), qdd, qd], -1)
            if xp is np
            else torch.cat([self.alpha * (u - p), qdd, qd], -1)
        )

    def rk4_step(self, x: Any, u: Any, dt: float) -> Any:
        """One classical RK4 step of ``dt`` seconds with the command held."""
        k1 = self.derivative(x, u)
        k2 = self.derivative(x + (0.5 * dt) * k1, u)
        k3 = self.derivative(x + (0.5 * dt) * k2, u)
        k4 = self.derivative(x + dt * k3, u)
        return x + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)

    def energy(self, x: Any) -> Any:
        """Kinetic + spring + gravitational energy (J) of states (..., 8)."""
        qd, q = x[..., 4:6], x[..., 6:8]
        mq = self.mass_matrix(q)
        kin = 0.5 * (qd[..., :, None] * mq * qd[..., None, :]).sum((-1, -2))
        return kin + 0.5 * self.k * (q * q).sum(-1) + self.potential(q)


@functools.lru_cache(maxsize=64)
def kernel(params: JointParams) -> JointKernel:
    """The (cached) kernel of a parameter set."""
    return JointKernel(params)


def _params(params: JointParams | None) -> JointParams:
    return params if params is not None else JointParams()


def mass_matrix(q: Any, params: JointParams | None = None) -> Any:
    """M(q): (..., 2) rad → (..., 2, 2) kg·m²."""
    return kernel(_params(params)).mass_matrix(q)


def coriolis_matrix(q: Any, qd: Any, params: JointParams | None = None) -> Any:
    """C(q, q̇): (..., 2), (..., 2) → (..., 2, 2)."""
    return kernel(_params(params)).coriolis_matrix(q, qd)


def gravity_torque(q: Any, params: JointParams | None = None) -> Any:
    """g(q) = ∂V/∂q: (..., 2) → (..., 2) N·m."""
    return kernel(_params(params)).gravity(q)


def derivative(x: Any, u: Any, params: JointParams | None = None) -> Any:
    """ẋ = f(x, u) of Eq. 4: x (..., 8), u (..., 4) kPa → (..., 8)."""
    return kernel(_params(params)).derivative(x, u)


def rk4_step(x: Any, u: Any, dt: float = DT_SIM, params: JointParams | None = None) -> Any:
    """One RK4 step (default 1 ms) with the command ``u`` held: (..., 8), (..., 4) → (..., 8)."""
    return kernel(_params(params)).rk4_step(x, u, dt)


def static_equilibrium(p: np.ndarray, params: JointParams | None = None, iters: int = 60) -> np.ndarray:
    """Angles (..., 2) at rest under held pressures p (..., 4) kPa: solves k q + g(q) = c Δp by Newton.

    With the upright mounting q is parallel to the torque, so this is a 1-D problem along it; the Jacobian is
    taken by central differences (float64). Raises if it does not converge.
    """
    ker = kernel(_params(params))
    p = np.asarray(p, dtype=np.float64)
    tau = ker.c * (p[..., 0::2] - p[..., 1::2])
    q = tau / ker.k
    eps = 1e-6
    eye = np.eye(2)
    for _ in range(iters):
        res = ker.k * q + ker.gravity(q) - tau
        cols = [(ker.gravity(q + eps * eye[j]) - ker.gravity(q - eps * eye[j])) / (2 * eps) for j in range(2)]
        jac = ker.k * eye + np.stack(cols, -1)
        step = np.linalg.solve(jac, res[..., None])[..., 0]
        q = q - step
        if np.abs(step).max() < 1e-13:
            return q
    raise RuntimeError("static_equilibrium did not converge")


class AnalyticalStepModel(nn.Module):
    """The analytical model as a batched one-step model at ``dt`` (0.02 s): RK4 at ``dt_sim`` inside.

    step(x: (B, 8), u: (B, 4) kPa) -> (B, 8); the command is clamped to 8–400 kPa and held over the step.
    forward(x, u) -> the change of state (differentiable). Device and dtype follow the inputs.
    """

    def __init__(
        self, params: JointParams | None = None, dt: float = DT_MODEL, dt_sim: float = DT_SIM
    ) -> None:
        super().__init__()
        self.params = _params(params)
        self.dt = float(dt)
        self.n_sub = max(1, round(self.dt / dt_sim))
        self.dt_sim = self.dt / self.n_sub
        self.kernel = JointKernel(self.params)

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        u = clamp_pressure(u)
        y = x
        for _ in range(self.n_sub):
            y = self.kernel.rk4_step(y, u, self.dt_sim)
        return y - x

    @torch.no_grad()
    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        u = clamp_pressure(u)
        y = x
        for _ in range(self.n_sub):
            y = self.kernel.rk4_step(y, u, self.dt_sim)
        return y

    def describe(self) -> dict[str, object]:
        return {
            "kind": "analytical",
            "params": self.params.model_dump(),
            "dt": self.dt,
            "dt_sim": self.dt_sim,
        }
