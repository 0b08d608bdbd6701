"""A rig that drifts while it runs: the robot changes under the controller, with a known ground truth.

A :class:`DriftConfig` (``RigConfig.drift``) holds up to one drift of each kind; each starts at ``start_s`` (plant
time, s, from the run's start), reaches its full ``magnitude`` after ``duration_s`` (0: a step) along a linear
ramp, and stays there:

- ``stiffness``: the joint's stiffness k (both axes, L1's mismatch included) × a factor (``scale``; 0.2–5);
- ``rest_offset``: the plastic rest configuration q_rest shifted by ``delta`` (rad, per axis (u, v));
- ``leak``: chamber ``chamber`` (1–4) leaks to atmosphere at ``rate`` (1/s): ṗ −= rate · p (p gauge, kPa);
- ``payload``: a payload of ``mass_kg`` (kg) added to the joint (distributed like its own mass: inertia and
  gravity torque scale by 1 + mass_kg/m);
- ``supply``: the supply pressure's set point falls by ``fraction`` (0–0.9; a tiring compressor; L2 only).

``seed`` with ``start_jitter_s`` > 0 shifts every drift's start by its own uniform draw in ±jitter (reproducible:
the same seed, the same starts); :meth:`DriftConfig.resolved_starts` gives the starts that ran. The whole config
is part of the rig's spec, so it is recorded with every dataset and experiment (``params``). No drift
(``drift=None`` or an empty config) leaves the rig bit-identical to a rig without the option.

:meth:`DriftConfig.settled` is the drifted rig itself: every drift at its full magnitude from t = 0 (to collect
data on the robot as it is after the drift, e.g. for an offline retrained N_err).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictInt

#: The drift kinds, in the order their starts are jittered.
DRIFT_KINDS = ("stiffness", "rest_offset", "leak", "payload", "supply")
#: Longest start or duration (s) a drift may have (an experiment lasts at most an hour).
MAX_DRIFT_S = 3600.0


class _Drift(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    start_s: float = Field(0.0, ge=0, le=MAX_DRIFT_S, description="Plant time the drift starts at (s)")
    duration_s: float = Field(0.0, ge=0, le=MAX_DRIFT_S, description="Ramp length (s); 0: a step")

    def ramp(self, t: float, start: float) -> float:
        """The drift's progress at plant time ``t`` (s): 0 before ``start``, 1 after start + duration."""
        if t < start:
            return 0.0
        if self.duration_s <= 0.0:
            return 1.0
        return min(1.0, (t - start) / self.duration_s)


class StiffnessDrift(_Drift):
    """The joint's stiffness × ``scale`` (both axes) at the end of the ramp."""

    scale: float = Field(1.0, ge=0.2, le=5.0, description="Final stiffness factor (1: unchanged)")


class RestOffsetDrift(_Drift):
    """The rest configuration shifted by ``delta`` (rad) at the end of the ramp."""

    delta: tuple[float, float] = Field(
        (0.0, 0.0), description="Final shift of the rest angles (rad, u and v), each in ±0.5"
    )

    def model_post_init(self, _ctx: Any) -> None:
        for i, d in enumerate(self.delta):
            if not (math.isfinite(d) and -0.5 <= d <= 0.5):
                raise ValueError(f"delta.{i}: {d!r} is not in [-0.5, 0.5] rad")


class LeakDrift(_Drift):
    """Chamber ``chamber`` leaks to atmosphere at ``rate`` (1/s) at the end of the ramp."""

    chamber: StrictInt = Field(1, ge=1, le=4, description="The leaking chamber (1–4)")
    rate: float = Field(0.0, ge=0, le=20, description="Final leak rate (1/s): ṗ −= rate · p")


class PayloadDrift(_Drift):
    """A payload of ``mass_kg`` added to the joint at the end of the ramp."""

    mass_kg: float = Field(0.0, ge=0, le=20, description="Added mass (kg), distributed like the joint's own")


class SupplyDrift(_Drift):
    """The supply pressure's set point lowered by ``fraction`` at the end of the ramp (the valve layer only)."""

    fraction: float = Field(0.0, ge=0, le=0.9, description="Final relative drop of the supply pressure")


class DriftConfig(BaseModel):
    """How the rig drifts during a run (module docstring). Times in s of plant time from the run's start."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    stiffness: StiffnessDrift | None = Field(None, description="Stiffness ramp")
    rest_offset: RestOffsetDrift | None = Field(None, description="Rest-offset ramp")
    leak: LeakDrift | None = Field(None, description="A leaking chamber")
    payload: PayloadDrift | None = Field(None, description="A payload step or ramp")
    supply: SupplyDrift | None = Field(None, description="Supply sag")
    seed: StrictInt = Field(0, ge=0, le=2**31 - 1, description="Seed of the start jitter")
    start_jitter_s: float = Field(
        0.0, ge=0, le=600, description="Each start shifted by U(±jitter) s (seeded)"
    )

    @property
    def active(self) -> bool:
        """True when some drift is configured (an empty config is no drift)."""
        return any(getattr(self, k) is not None for k in DRIFT_KINDS)

    def resolved_starts(self) -> dict[str, float]:
        """The start (s) of each configured drift after the seeded jitter (never before 0)."""
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0xD21F7]))
        jit = rng.uniform(-1.0, 1.0, len(DRIFT_KINDS)) * self.start_jitter_s
        out: dict[str, float] = {}
        for i, k in enumerate(DRIFT_KINDS):
            d = getattr(self, k)
            if d is not None:
                out[k] = max(0.0, d.start_s + (float(jit[i]) if self.start_jitter_s > 0 else 0.0))
        return out

    def end_s(self) -> float:
        """When the last drift has reached its full magnitude (s; 0 without drift)."""
        starts = self.resolved_starts()
        return max((starts[k] + getattr(self, k).duration_s for k in starts), default=0.0)

    def settled(self) -> DriftConfig:
        """The drifted rig: every drift at its full magnitude from t = 0 (no jitter)."""
        upd: dict[str, Any] = {"start_jitter_s": 0.0}
        for k in DRIFT_KINDS:
            d = getattr(self, k)
            if d is not None:
                upd[k] = d.model_copy(update={"start_s": 0.0, "duration_s": 0.0})
        return self.model_copy(update=upd)


class DriftState:
    """The drift's values at plant time t, for the mechanics and valve layers (cached per t: the four RK4 stages
    of a step share it). Values are multipliers / offsets on the undrifted rig's own numbers."""

    def __init__(self, cfg: DriftConfig) -> None:
        self.cfg = cfg
        self.starts = cfg.resolved_starts()
        self._t = math.nan
        self.k_scale = 1.0
        self.rest_delta = np.zeros(2)
        self.leak = np.zeros(4)
        self.mass_add = 0.0
        self.supply_scale = 1.0

    def _r(self, kind: str, t: float) -> float:
        d = getattr(self.cfg, kind)
        return 0.0 if d is None else d.ramp(t, self.starts[kind])

    def at(self, t: float) -> DriftState:
        """Update the values to plant time ``t`` (s); returns self."""
        if t == self._t:
            return self
        self._t = t
        c = self.cfg
        if c.stiffness is not None:
            self.k_scale = 1.0 + (c.stiffness.scale - 1.0) * self._r("stiffness", t)
        if c.rest_offset is not None:
            self.rest_delta = np.asarray(c.rest_offset.delta, dtype=float) * self._r("rest_offset", t)
        if c.leak is not None:
            leak = np.zeros(4)
            leak[c.leak.chamber - 1] = c.leak.rate * self._r("leak", t)
            self.leak = leak
        if c.payload is not None:
            self.mass_add = c.payload.mass_kg * self._r("payload", t)
        if c.supply is not None:
            self.supply_scale = 1.0 - c.supply.fraction * self._r("supply", t)
        return self

    def describe(self) -> dict[str, Any]:
        return {"config": self.cfg.model_dump(mode="json"), "starts": self.starts, "end_s": self.cfg.end_s()}


def drift_state(cfg: DriftConfig | None) -> DriftState | None:
    """The run's drift state, or None where nothing drifts (the rig's code path then is unchanged)."""
    return DriftState(cfg) if cfg is not None and cfg.active else None


DriftKind = Literal["stiffness", "rest_offset", "leak", "payload", "supply"]
