"""The rig's one-run fast path: the same RK4 step as :class:`~core.plants.rig.sim.RigSim`, in Python floats.

A single run (a :class:`~core.plants.rig.plant.RigPlant`, the rig the real-time loop steps in wall-clock time) is
numpy's worst case: every operation on a 4-vector costs its ~1 µs of dispatch, and one derivative of the batched
layers is ~120 µs (≈0.5 ms of compute per simulated ms at 1 ms RK4 steps). Here the same formulas run on floats,
term by term, ≈8× faster, so a rig stepping in real time leaves the CPU (and the GIL) to the planner.

The formulas are those of :mod:`~core.plants.rig.valves` and :mod:`~core.plants.rig.mechanics` (drift included),
read from the same layer objects, so there is one set of parameters. Only the summation order differs (the
series by Horner here, by a matrix product there): tests hold the two paths equal to ≈1e-12 per step. Past the
series' switch angle (φ > 2 rad, outside every rig's workspace) the closed form comes from the batched kernel.

State (15 floats): p1..p4 (kPa), u̇, v̇ (rad/s), u, v (rad), z_u, z_v, τ_maxwell (branch-major: b0u, b0v, b1u, b1v;
N·m), p_supply (kPa gauge).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from core.physics.model import _IDX
from core.physics.series import N_TERMS
from core.plants.rig.config import P_ATM

if TYPE_CHECKING:
    from core.plants.rig.mechanics import MechanicsLayer
    from core.plants.rig.valves import ValveLayer

_NEEDED = ("Bm", "Bs", "Gm", "Gs", "Es", "F", "Fs")


def _pair(a: object) -> tuple[float, float]:
    b = np.broadcast_to(np.asarray(a, dtype=np.float64), (2,))
    return float(b[0]), float(b[1])


def _quad(a: object) -> tuple[float, float, float, float]:
    b = np.broadcast_to(np.asarray(a, dtype=np.float64), (4,))
    return float(b[0]), float(b[1]), float(b[2]), float(b[3])


class ScalarRig:
    """The derivative and RK4 step of one rig run, on Python floats (module docstring)."""

    def __init__(self, mech: MechanicsLayer, valves: ValveLayer) -> None:
        self.mech, self.valves = mech, valves
        kern = mech.kernel
        coef = kern._coef_np  # (N_TERMS, 9), lowest power first
        # Horner coefficients per needed function, highest power first
        needed = (
            _NEEDED[:5] if kern.upright else _NEEDED
        )  # F and F' enter the gravity of a tilted mounting only
        self._series = {
            name: [float(coef[k, _IDX[name]]) for k in range(N_TERMS - 1, -1, -1)] for name in needed
        }
        sw = kern.phi_switch or 2.0
        self._s_sw = sw * sw
        self._upright = kern.upright
        self._mgh = kern.mgh
        self._gdir = tuple(float(c) for c in kern.gdir)
        # mechanics
        self.m = float(mech.m)
        self.k = _pair(mech.k)
        self.d = _pair(mech.d)
        self.c = _quad(mech.c)
        self.coupling = _pair(mech.coupling)
        self.kp, self.droop = float(mech.kp), float(mech.droop)
        self.onset, self.gamma = float(mech.onset), float(mech.gamma)
        self.stiff_coef = _pair(mech.stiff_coef)
        self.tau_c, self.eps_v = float(mech.tau_c), float(mech.eps_v)
        self.hyst = bool(mech.hyst)
        self.tau_h = _pair(mech.tau_h)
        self.delta = float(mech.delta)
        kb = np.asarray(mech.k_b, dtype=np.float64).reshape(2, 2)
        tb = np.asarray(mech.t_b, dtype=np.float64).reshape(2, 2)
        self.k_b = tuple(float(v) for v in kb.reshape(-1))  # branch-major (b0u, b0v, b1u, b1v)
        self.t_b = tuple(float(v) for v in tb.reshape(-1))
        # valves
        self.v_on = bool(valves.on)
        self.ps0 = float(valves.ps0)
        self.tau_s, self.sag = float(valves.tau_s), float(valves.sag)
        self.g_fill, self.g_vent = float(valves.g_fill), float(valves.g_vent)
        self.b = float(valves.b)
        self.band = float(valves.band)
        self.lam_sigma = _quad(valves.lam_sigma)
        self.a_fill, self.a_vent = float(valves.a_fill), float(valves.a_vent)
        self.drift = mech.drift_state  # the mechanics' and the valves' drift states are built from one config
        self._vdrift = valves.drift_state

    # ------------------------------------------------------------------------------------------------------
    def _functions(self, s: float) -> dict[str, float]:
        if s >= self._s_sw:  # closed form (outside every rig's workspace): the batched kernel's
            f = self.mech.kernel.functions(np.array([s]))[0]
            return {n: float(f[_IDX[n]]) for n in _NEEDED}
        out = {}
        for name, cs in self._series.items():
            acc = cs[0]
            for c in cs[1:]:
                acc = acc * s + c
            out[name] = acc
        return out

    def _psi(self, ratio: float) -> float:
        b = self.b
        if ratio <= b:
            return 1.0
        x = (ratio - b) / (1 - b)
        x = 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)
        return math.sqrt(1.0 - x * x)

    def derivative(
        self,
        x: list[float],
        u: tuple[float, float, float, float],
        rest: tuple[float, float],
        t: float,
    ) -> list[float]:
        """ẋ (15) of the rig state x (15) under command u (4, kPa) with the rest angles ``rest`` (rad) at time t."""
        p0, p1, p2, p3, ud, vd, qu, qv, zu, zv, tm0, tm1, tm2, tm3, ps = x
        p = (p0, p1, p2, p3)
        qd = (ud, vd)
        q = (qu, qv)
        ds = self.drift.at(t) if self.drift is not None else None
        vds = self._vdrift.at(t) if self._vdrift is not None else None
        # ---- valves (valves.ValveLayer.derivative)
        if not self.v_on:
            dp = [(self.a_fill if (u[i] - p[i]) > 0 else self.a_vent) * (u[i] - p[i]) for i in range(4)]
            if vds is not None:
                lk = vds.leak
                dp = [dp[i] - float(lk[i]) * p[i] for i in range(4)]
            dps = 0.0
        else:
            big_ps = ps + P_ATM
            dp = [0.0] * 4
            f_in_sum = 0.0
            band = self.band
            for i in range(4):
                big_p = p[i] + P_ATM
                xv = (u[i] - p[i]) / band
                xv = -1.0 if xv < -1.0 else (1.0 if xv > 1.0 else xv)
                f_in = self.g_fill * (xv if xv > 0.0 else 0.0) * big_ps * self._psi(big_p / big_ps)
                f_out = self.g_vent * (-xv if xv < 0.0 else 0.0) * big_p * self._psi(P_ATM / big_p)
                ls = self.lam_sigma[i]
                a = i >> 1
                dp[i] = (f_in - f_out - big_p * (qd[a] * ls)) / (1.0 + ls * q[a])
                f_in_sum += f_in
            ps0 = self.ps0
            if vds is not None:
                lk = vds.leak
                dp = [dp[i] - float(lk[i]) * p[i] for i in range(4)]
                ps0 = ps0 * vds.supply_scale
            dps = (ps0 - ps) / self.tau_s - self.sag * f_in_sum
        # ---- mechanics (mechanics.MechanicsLayer.derivative)
        s = qu * qu + qv * qv
        f = self._functions(s)
        m = self.m if ds is None else self.m + ds.mass_add
        b, bs, g, gs = m * f["Bm"], m * f["Bs"], m * f["Gm"], m * f["Gs"]
        qq = qu * ud + qv * vd
        vv = ud * ud + vd * vd
        c1 = 2 * bs * qq
        c2 = gs * qq * qq + (g - bs) * vv
        ksc = 1.0 if ds is None else ds.k_scale
        c = self.c
        cp = (c[0] * p0, c[1] * p1, c[2] * p2, c[3] * p3)
        pair = (cp[0] - cp[1], cp[2] - cp[3])
        cu, cv = self.coupling
        ptau = [pair[0] + cu * pair[1], pair[1] + cv * pair[0]]
        if self.droop:
            dr = 1.0 - self.droop * s
            ptau = [ptau[0] * dr, ptau[1] * dr]
        # gravity (JointKernel._gravity), scaled with a payload
        mgh = self._mgh
        if self._upright:
            grav = [2 * mgh * f["Es"] * qu, 2 * mgh * f["Es"] * qv]
        else:
            nx, ny, nz = self._gdir
            ff, fs, es = f["F"], f["Fs"], f["Es"]
            grav = [
                -mgh * (nx * qv * fs * 2 * qu - ny * (ff + 2 * qu * qu * fs) + nz * 2 * qu * es),
                -mgh * (nx * (ff + 2 * qv * qv * fs) - ny * 2 * qu * qv * fs + nz * 2 * qv * es),
            ]
        if ds is not None:
            gsc = m / self.m
            grav = [grav[0] * gsc, grav[1] * gsc]
        tau = [0.0, 0.0]
        tms = (tm0 + tm2, tm1 + tm3)  # Σ over the branches, per axis
        z = (zu, zv)
        for a in range(2):
            k = self.k[a] * ksc
            k_eff = k + self.kp * 0.5 * (p[2 * a] + p[2 * a + 1]) if self.kp else k
            ta = ptau[a] - k_eff * (q[a] - rest[a]) - self.d[a] * qd[a] - (c1 * qd[a] + c2 * q[a])
            ta = ta - grav[a]
            if self.gamma:
                xx = abs(q[a]) - self.onset
                if xx > 0.0:
                    sg = 1.0 if q[a] > 0 else (-1.0 if q[a] < 0 else 0.0)
                    ta = ta - sg * (self.stiff_coef[a] * ksc) * xx * xx * xx
            if self.tau_c:
                ta = ta - self.tau_c * math.tanh(qd[a] / self.eps_v)
            if self.hyst:
                ta = ta - self.tau_h[a] * z[a] - tms[a]
            tau[a] = ta
        if self.hyst:
            dz = [(qd[a] - 0.5 * (abs(qd[a]) * z[a] + qd[a] * abs(z[a]))) / self.delta for a in range(2)]
            tmv = (tm0, tm1, tm2, tm3)
            dtm = [self.k_b[i] * qd[i & 1] - tmv[i] / self.t_b[i] for i in range(4)]
        else:
            dz = [0.0, 0.0]
            dtm = [0.0, 0.0, 0.0, 0.0]
        qy = qu * tau[0] + qv * tau[1]
        w = g * qy / (b + g * s)
        qdd = [(tau[0] - w * qu) / b, (tau[1] - w * qv) / b]
        return [*dp, qdd[0], qdd[1], ud, vd, dz[0], dz[1], *dtm, dps]

    def rk4(self, x: list[float], u: tuple[float, float, float, float], t: float, dt: float) -> list[float]:
        """One RK4 step of ``dt`` s from x (15) at time t under the held command u (4, kPa)."""
        r = self.mech.rest(t)
        rest = (float(r[0]), float(r[1]))
        f = self.derivative
        h = 0.5 * dt
        k1 = f(x, u, rest, t)
        k2 = f([a + h * b for a, b in zip(x, k1, strict=True)], u, rest, t)
        k3 = f([a + h * b for a, b in zip(x, k2, strict=True)], u, rest, t)
        k4 = f([a + dt * b for a, b in zip(x, k3, strict=True)], u, rest, t)
        w = dt / 6.0
        return [
            a + w * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)
        ]
