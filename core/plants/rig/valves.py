"""L2 valves and flow: an embedded saturating P pressure loop driving a proportional valve per chamber.

Flow by the ISO 6358 form ṁ ∝ a·P_up·ψ(P_down/P_up), ψ = 1 when choked (ratio ≤ b), else
sqrt(1 − ((ratio − b)/(1 − b))²). Chambers fill from a finite supply reservoir (it sags when several fill at once
and is refilled by a compressor) and vent to atmosphere, so filling and venting are asymmetric and
level-dependent. Chamber volume grows with its bellows length: ṗ = (ṁ_in − ṁ_out)/V − P V̇/V (isothermal,
normalised to the rest volume). All pressures in kPa (gauge outside, absolute inside the flow law).
"""

from __future__ import annotations

import numpy as np

from core.plants.rig.config import P_ATM, RigParams
from core.plants.rig.drift import drift_state

#: Bellows length change sign per chamber on its axis: p1 (+y) and p3 (−x) lengthen with +u / +v.
SIGMA = np.array([1.0, -1.0, 1.0, -1.0])


def psi(ratio: np.ndarray, b: float) -> np.ndarray:
    """ISO 6358 flow function of the pressure ratio P_down/P_up (0 for ratio ≥ 1)."""
    x = np.clip((ratio - b) / (1 - b), 0.0, 1.0)
    return np.where(ratio <= b, 1.0, np.sqrt(1.0 - x * x))


class ValveLayer:
    """ṗ of the chambers and of the supply from the command, chamber pressures and joint motion."""

    def __init__(self, rp: RigParams) -> None:
        self.on = rp.config.l2_valves
        self.ps0 = float(rp["supply_kpa"])
        self.tau_s = float(rp["supply_tau_s"])
        self.sag = float(rp["supply_sag"])
        self.g_fill = float(rp["fill_conductance"])
        self.g_vent = float(rp["vent_conductance"])
        self.b = float(rp["critical_ratio"])
        self.band = float(rp["valve_band_kpa"])
        self.lam = float(rp["volume_gain"])
        self.lam_sigma = self.lam * SIGMA
        self.a_fill = float(rp["alpha_fill"])
        self.a_vent = float(rp["alpha_vent"])
        self.drift_state = drift_state(rp.config.drift)  # a leak, supply sag (None: nothing drifts)

    def derivative(
        self,
        p: np.ndarray,
        ps: np.ndarray,
        u: np.ndarray,
        q: np.ndarray,
        qd: np.ndarray,
        t: float = 0.0,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(ṗ (B, 4), ṗ_supply (B,)) for pressures p (B, 4), supply ps (B,), command u (B, 4), q, q̇ (B, 2) at plant
        time t (s; only a drift reads it)."""
        ds = self.drift_state.at(t) if self.drift_state is not None else None
        e = u - p
        if not self.on:
            dp0 = np.where(e > 0, self.a_fill, self.a_vent) * e
            return (dp0 if ds is None else dp0 - ds.leak * p), np.zeros_like(ps)
        big_p = p + P_ATM
        big_ps = ps[:, None] + P_ATM
        xv = np.clip(e / self.band, -1.0, 1.0)
        # one ψ evaluation for both directions: fill (chamber/supply) and vent (atmosphere/chamber)
        flow = psi(np.concatenate([big_p / big_ps, P_ATM / big_p], -1), self.b)
        f_in = self.g_fill * np.maximum(xv, 0.0) * big_ps * flow[:, :4]
        f_out = self.g_vent * np.maximum(-xv, 0.0) * big_p * flow[:, 4:]
        qq = np.repeat(q, 2, axis=1)  # [u, u, v, v]
        vdot = np.repeat(qd, 2, axis=1) * self.lam_sigma
        dp = (f_in - f_out - big_p * vdot) / (1.0 + self.lam_sigma * qq)
        ps0 = self.ps0
        if ds is not None:  # a leaking chamber, a sagging supply
            dp = dp - ds.leak * p
            ps0 = ps0 * ds.supply_scale
        dps = (ps0 - ps) / self.tau_s - self.sag * f_in.sum(-1)
        return dp, dps
