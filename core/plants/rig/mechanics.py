"""The rig's joint: the analytical M, C, g with L1's mismatched parameters, L3's nonlinear stiffness and friction,
and L4's hysteresis (Bouc–Wen), creep (Maxwell branches) and plastic rest offset.

Torque on the joint (per axis, N·m):
    τ = c(q)·[pair torques with per-chamber gains and cross-axis coupling]
        − k_eff (q − q_rest(t)) − d q̇ − stiffening(q) − τ_c tanh(q̇/ε_v) − τ_h z − Σ τ_maxwell
with k_eff = k + k_p · mean pair pressure, c(q) = 1 − ε|q|², stiffening k γ x³/w² past the onset.
Hidden states: z (2) Bouc–Wen, ż = (q̇ − ½(|q̇| z + q̇ |z|))/δ; τ_maxwell (2 branches × 2 axes), τ̇ = k_b q̇ − τ/T_b.
"""

from __future__ import annotations

import math

import numpy as np

from core.physics.model import _IDX, JointKernel
from core.physics.params import JointParams
from core.plants.rig.config import RigParams
from core.plants.rig.drift import drift_state


class MechanicsLayer:
    """q̈, ż and the Maxwell torques' rates from pressures, the joint state and the hidden states."""

    def __init__(self, rp: RigParams) -> None:
        j = rp.joint
        m = j.m * float(rp["mass_scale"])
        # the series is exact to ≈1e-15 up to φ = 2 rad: the rig skips the closed form inside its workspace
        self.kernel = JointKernel(JointParams(**{**j.model_dump(), "m": m}), phi_switch=2.0)
        self.m = m
        self.k = j.k_s * rp["stiffness_scale"]  # (2,)
        self.d = j.k_d * float(rp["damping_scale"])
        self.c = j.k_prs * rp["gain_scale"]  # (4,)
        self.coupling = rp["coupling"]
        nl = rp.config.l3_nonlinear
        self.kp = float(rp["pressure_stiffness"]) if nl else 0.0
        self.droop = float(rp["gain_droop"]) / (math.pi / 2) ** 2 if nl else 0.0
        self.q_lim = float(rp["q_limit"])
        self.onset = float(rp["stiffen_onset"]) * self.q_lim
        self.width = self.q_lim - self.onset
        self.gamma = float(rp["stiffen_gain"]) if nl else 0.0
        self.tau_c = float(rp["coulomb_nm"]) if nl else 0.0
        self.eps_v = float(rp["coulomb_vel"])
        hy = rp.config.l4_hysteresis
        self.hyst = hy
        self.tau_h = float(rp["hysteresis_torque"]) * self.k * self.q_lim if hy else np.zeros(2)
        self.delta = float(rp["hysteresis_width"])
        self.k_b = (
            (rp["creep_fractions"][:, None] * self.k[None, :]) if hy else np.zeros((2, 2))
        )  # (branch, axis)
        self.t_b = rp["creep_times_s"][:, None] * np.ones((1, 2))
        self.q0 = rp["rest_offset"] if hy else np.zeros(2)
        self.drift = float(rp["offset_drift"]) if hy else 0.0
        self.drift_w = 2 * math.pi / float(rp["offset_drift_period_s"])
        self._rest_t = math.nan
        self._rest = self.q0
        self.stiff_coef = self.k * self.gamma / self.width**2
        self.drift_state = drift_state(rp.config.drift)  # None: nothing drifts (this code path is unchanged)

    def rest(self, t: float) -> np.ndarray:
        """The plastic rest configuration q_rest(t) (2,) rad, drifting slowly."""
        ds = self.drift_state
        if self.drift == 0.0 and ds is None:
            return self.q0
        if t != self._rest_t:  # the four RK4 stages of a step share t
            self._rest_t = t
            self._rest = self.q0 + self.drift * np.array(
                [math.sin(self.drift_w * t), math.sin(self.drift_w * t + 2.0)]
            )
            if ds is not None:
                self._rest = self._rest + ds.at(t).rest_delta
        return self._rest

    def pressure_torque(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Torque (B, 2) of chamber pressures p (B, 4) kPa at angles q (B, 2)."""
        cp = self.c * p
        pair = cp[:, 0::2] - cp[:, 1::2]
        tau = pair + self.coupling * pair[:, ::-1]
        if self.droop:
            tau = tau * (1.0 - self.droop * (q * q).sum(-1, keepdims=True))
        return tau

    def derivative(
        self, p: np.ndarray, qd: np.ndarray, q: np.ndarray, z: np.ndarray, tm: np.ndarray, t: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q̈ (B, 2), ż (B, 2), τ̇_maxwell (B, 2, 2))."""
        s = (q * q).sum(-1)
        f = self.kernel.functions(s)
        ds = self.drift_state.at(t) if self.drift_state is not None else None
        m = self.m if ds is None else self.m + ds.mass_add  # a payload (drift)
        mf = m * f[:, _IDX["Bm"] : _IDX["Gs"] + 1]  # Bm, Bs, Gm, Gs (contiguous)
        b, bs, g, gs = mf[:, 0], mf[:, 1], mf[:, 2], mf[:, 3]
        qq = (q * qd).sum(-1)
        vv = (qd * qd).sum(-1)
        cqd = (2 * bs * qq)[:, None] * qd + (gs * qq * qq + (g - bs) * vv)[:, None] * q
        k = self.k if ds is None else self.k * ds.k_scale  # a stiffness ramp (drift)
        k_eff = k + self.kp * 0.5 * (p[:, 0::2] + p[:, 1::2]) if self.kp else k
        tau = self.pressure_torque(p, q) - k_eff * (q - self.rest(t)) - self.d * qd - cqd
        grav = self.kernel._gravity(q, f)
        tau = tau - (grav if ds is None else grav * (m / self.m))
        if self.gamma:
            x = np.maximum(np.abs(q) - self.onset, 0.0)
            coef = self.stiff_coef if ds is None else self.stiff_coef * ds.k_scale
            tau = tau - np.sign(q) * coef * x * x * x
        if self.tau_c:
            tau = tau - self.tau_c * np.tanh(qd / self.eps_v)
        if self.hyst:
            tau = tau - self.tau_h * z - tm.sum(1)
            dz = (qd - 0.5 * (np.abs(qd) * z + qd * np.abs(z))) / self.delta
            dtm = self.k_b * qd[:, None, :] - tm / self.t_b
        else:
            dz = np.zeros_like(z)
            dtm = np.zeros_like(tm)
        qy = (q * tau).sum(-1)
        qdd = (tau - (g * qy / (b + g * s))[:, None] * q) / b[:, None]
        return qdd, dz, dtm
