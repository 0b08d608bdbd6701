"""The virtual rig's configuration: layer switches, explicit overrides, and the instance draw (L1's parameters).

A rig instance is a robot: :func:`resolve` turns a :class:`RigConfig` into :class:`RigParams`, every number the
simulation uses. ``instance_seed=None`` is the default robot (calibrated against the paper's real-robot networks,
see docs/physics.md); another seed draws every parameter from :data:`INSTANCE_RANGES` around the defaults,
reproducibly. Explicit overrides apply last.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictInt, ValidationError, field_validator

from core.physics.params import JointParams
from core.plants.rig.drift import DriftConfig

P_ATM = 101.325  # kPa absolute

#: The default robot (one fixed instance). Scales multiply the nominal values of physics.md.
DEFAULTS: dict[str, Any] = {
    # L1 parameter mismatch
    "mass_scale": 1.5,
    "stiffness_scale": (0.362, 0.398),  # per axis (u, v); a real identification found −61 %
    "damping_scale": 0.9,
    "gain_scale": (1.052, 1.039, 0.955, 1.04),  # per chamber
    "coupling": (0.024, -0.039),  # τ_u += ε_u τ_v-pair, τ_v += ε_v τ_u-pair
    "alpha_fill": 3.0,  # 1/s, first-order pressures when the valve layer is off
    "alpha_vent": 12.0,
    # L2 valves and flow
    "supply_kpa": 440.0,  # gauge: barely above the top command, so the top of the range fills supply-limited
    "supply_tau_s": 0.9,  # compressor refill time constant
    "supply_sag": 0.34,  # chamber / reservoir volume ratio
    "fill_conductance": 0.89,  # 1/s (normalised: ṗ_max = G · P_supply,abs)
    "vent_conductance": 6.5,
    "critical_ratio": 0.45,  # ISO 6358 b
    "valve_band_kpa": 21.0,  # the embedded P loop saturates beyond this error
    "volume_gain": 0.3,  # relative chamber volume change per rad of bend
    "delay_ms": 10,  # tubing plus one sample of command latency
    # L3 nonlinear stiffness and friction
    "stiffen_onset": 0.8,  # fraction of the joint limit
    "stiffen_gain": 4.45,  # stiffness rises by 1 + 3·gain at the limit
    "q_limit": 1.5708,
    "pressure_stiffness": 0.012,  # N·m/rad per kPa of mean pair pressure
    "gain_droop": 0.2,  # ε (π/2)²: torque gain lost at the limit
    "coulomb_nm": 0.25,
    "coulomb_vel": 0.05,  # rad/s
    # L4 hysteresis, creep, plastic offset
    "hysteresis_torque": 0.08,  # fraction of k·q_max
    "hysteresis_width": 0.05,  # rad
    "creep_fractions": (0.10, 0.05),  # Maxwell branch stiffness / k
    "creep_times_s": (0.8, 4.0),
    "rest_offset": (-0.155, 0.391),  # rad (u, v)
    "offset_drift": 0.01,  # rad amplitude of the slow drift
    "offset_drift_period_s": 120.0,
    # L5 sensing and timing
    "sensor_noise_deg": 0.2,  # per tracker, per axis
    "pressure_noise_kpa": 0.5,
    "pressure_quantum_kpa": 1.0,
    "sample_hz": 400.0,
    "jitter_ms": 1.0,  # uniform ± around the nominal interval
    "drop_prob": 0.005,
    "late_prob": 0.005,
    "late_ms": 6.0,
    "velocity_cutoff_hz": 15.0,
}

#: Ranges an instance seed draws from: ("rel", a) → default·(1 + U(−a, a)); ("abs", a) → default + U(−a, a).
INSTANCE_RANGES: dict[str, tuple[str, float]] = {
    "mass_scale": ("rel", 0.3),
    "stiffness_scale": ("rel", 0.2),
    "damping_scale": ("rel", 0.25),
    "gain_scale": ("rel", 0.08),
    "coupling": ("abs", 0.03),
    "alpha_fill": ("rel", 0.3),
    "alpha_vent": ("rel", 0.3),
    "supply_kpa": ("rel", 0.08),
    "fill_conductance": ("rel", 0.2),
    "vent_conductance": ("rel", 0.2),
    "critical_ratio": ("abs", 0.08),
    "valve_band_kpa": ("rel", 0.3),
    "volume_gain": ("rel", 0.3),
    "stiffen_onset": ("abs", 0.04),
    "stiffen_gain": ("rel", 0.4),
    "pressure_stiffness": ("rel", 0.4),
    "gain_droop": ("rel", 0.4),
    "coulomb_nm": ("rel", 0.5),
    "hysteresis_torque": ("rel", 0.35),
    "hysteresis_width": ("rel", 0.4),
    "creep_fractions": ("rel", 0.4),
    "creep_times_s": ("rel", 0.4),
    "rest_offset": ("abs", 0.12),
    "sensor_noise_deg": ("rel", 0.5),
    "jitter_ms": ("rel", 0.5),
}

#: Physically meaningful closed bounds [low, high] of every DEFAULTS entry an override may set (per element for
#: the per-axis / per-chamber ones). An override outside them is refused at validation time, naming the key.
OVERRIDE_BOUNDS: dict[str, tuple[float, float]] = {
    "mass_scale": (0.01, 100.0),
    "stiffness_scale": (0.01, 100.0),
    "damping_scale": (0.0, 100.0),
    "gain_scale": (0.0, 10.0),
    "coupling": (-1.0, 1.0),
    "alpha_fill": (0.01, 1000.0),
    "alpha_vent": (0.01, 1000.0),
    "supply_kpa": (1.0, 1000.0),
    "supply_tau_s": (1e-3, 1000.0),
    "supply_sag": (0.0, 10.0),
    "fill_conductance": (1e-3, 100.0),
    "vent_conductance": (1e-3, 100.0),
    "critical_ratio": (0.01, 0.99),
    "valve_band_kpa": (0.1, 1000.0),
    "volume_gain": (0.0, 10.0),
    "delay_ms": (0, 200),
    "stiffen_onset": (0.01, 1.0),
    "stiffen_gain": (0.0, 100.0),
    "q_limit": (0.1, 3.2),
    "pressure_stiffness": (0.0, 10.0),
    "gain_droop": (0.0, 1.0),
    "coulomb_nm": (0.0, 100.0),
    "coulomb_vel": (1e-4, 100.0),
    "hysteresis_torque": (0.0, 1.0),
    "hysteresis_width": (1e-4, 10.0),
    "creep_fractions": (0.0, 10.0),
    "creep_times_s": (1e-3, 1e4),
    "rest_offset": (-1.6, 1.6),
    "offset_drift": (0.0, 1.6),
    "offset_drift_period_s": (1.0, 1e6),
    "sensor_noise_deg": (0.0, 10.0),
    "pressure_noise_kpa": (0.0, 100.0),
    "pressure_quantum_kpa": (0.0, 100.0),
    "sample_hz": (50.0, 1000.0),
    "jitter_ms": (0.0, 100.0),
    "drop_prob": (0.0, 1.0),
    "late_prob": (0.0, 1.0),
    "late_ms": (0.0, 1000.0),
    "velocity_cutoff_hz": (0.1, 1000.0),
}
#: Largest instance seed (the range of every other seed in the project).
MAX_SEED = 2**31 - 1

Scale = Annotated[float, Field(ge=0.01, le=100.0)]
Offset = Annotated[float, Field(ge=-1.6, le=1.6)]


def _check_override(key: str, value: Any) -> Any:
    """``value`` for DEFAULTS[key] as plain Python numbers (a number, or one per element where the default has
    several: a single number is broadcast); ValueError naming ``overrides.<key>`` otherwise."""
    if key not in DEFAULTS:
        raise ValueError(f"overrides.{key}: unknown rig parameter (one of {', '.join(sorted(DEFAULTS))})")
    default = DEFAULTS[key]
    lo, hi = OVERRIDE_BOUNDS[key]
    n = len(default) if isinstance(default, tuple) else 0
    items = value if isinstance(value, list | tuple) else None
    if items is not None and (n == 0 or len(items) != n):
        want = f"{n} numbers or one" if n else "a number"
        raise ValueError(f"overrides.{key}: expected {want}")
    for v in items if items is not None else [value]:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ValueError(f"overrides.{key}: expected numbers")
        if not math.isfinite(v):
            raise ValueError(f"overrides.{key}: numbers must be finite")
        if not lo <= v <= hi:
            raise ValueError(f"overrides.{key}: must lie in [{lo:g}, {hi:g}]")
        if isinstance(default, int) and not isinstance(v, int):
            raise ValueError(f"overrides.{key}: expected an integer")
    return list(items) if items is not None else value


LAYERS = ("l1_params", "l2_valves", "l3_nonlinear", "l4_hysteresis", "l5_sensing")


class RigConfig(BaseModel):
    """What makes a rig: an instance, layer switches and explicit overrides (None: the instance's value)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    instance_seed: StrictInt | None = Field(
        None, ge=0, le=MAX_SEED, description="None: the default robot; else draw another robot"
    )
    l1_params: bool = Field(True, description="L1 parameter mismatch")
    l2_valves: bool = Field(True, description="L2 valves, flow and supply")
    l3_nonlinear: bool = Field(
        True, description="L3 stiffening, pressure-dependent stiffness and gain, friction"
    )
    l4_hysteresis: bool = Field(True, description="L4 Bouc–Wen hysteresis, creep, rest offset")
    l5_sensing: bool = Field(True, description="L5 sensor noise, differentiated velocities, jittered samples")
    # explicit overrides
    mass_scale: float | None = Field(None, ge=0.01, le=100)
    stiffness_scale: Scale | tuple[Scale, Scale] | None = Field(None, description="per axis (u, v) or both")
    damping_scale: float | None = Field(None, gt=0, le=100)
    rest_offset: tuple[Offset, Offset] | None = Field(None, description="rad (u, v)")
    supply_kpa: float | None = Field(None, gt=0, le=1000)
    hysteresis_torque: float | None = Field(None, ge=0, le=1)
    sensor_noise_deg: float | None = Field(None, ge=0, le=10)
    sample_hz: float | None = Field(None, ge=50, le=1000)
    delay_ms: StrictInt | None = Field(None, ge=0, le=200)
    overrides: dict[str, Any] = Field(
        default_factory=dict,
        max_length=len(DEFAULTS),
        description="any other DEFAULTS entry by name (bounds: OVERRIDE_BOUNDS)",
    )
    joint: dict[str, Any] = Field(
        default_factory=dict, max_length=16, description="nominal JointParams overrides (validated as such)"
    )
    dt_sim: float = Field(1e-3, ge=1e-4, le=2e-3)
    drift: DriftConfig | None = Field(
        None, description="How the robot changes during a run (core/plants/rig/drift.py); None: it does not"
    )

    @field_validator("overrides")
    @classmethod
    def _overrides(cls, v: dict[str, Any]) -> dict[str, Any]:
        return {k: _check_override(k, x) for k, x in v.items()}

    @field_validator("joint")
    @classmethod
    def _joint(cls, v: dict[str, Any]) -> dict[str, Any]:
        try:
            params = JointParams.model_validate(v)
        except ValidationError as exc:
            err = exc.errors()[0]
            loc = ".".join(str(p) for p in err.get("loc", ()))
            raise ValueError(f"joint.{loc}: {err.get('msg')}") from None
        # Plain numbers of the validated params (no nesting survives), only the keys that were given.
        return {k: getattr(params, k) for k in v}


@dataclasses.dataclass(frozen=True)
class RigParams:
    """Every number of one rig instance (resolved; arrays for per-axis / per-chamber values)."""

    config: RigConfig
    joint: JointParams  # the nominal model the mismatch is applied to
    values: dict[str, Any]

    def __getitem__(self, key: str) -> Any:
        return self.values[key]

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "rig",
            "config": self.config.model_dump(),
            "joint": self.joint.model_dump(),
            "values": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.values.items()},
            **(
                {"drift_starts": self.config.drift.resolved_starts()} if self.config.drift is not None else {}
            ),
        }


def draw_instance(seed: int) -> dict[str, Any]:
    """Another robot of the same kind: DEFAULTS perturbed within INSTANCE_RANGES, reproducibly."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5019]))
    out = dict(DEFAULTS)
    for name, (mode, a) in INSTANCE_RANGES.items():
        base = np.asarray(DEFAULTS[name], dtype=float)
        r = rng.uniform(-a, a, base.shape)
        val = base * (1 + r) if mode == "rel" else base + r
        out[name] = tuple(float(x) for x in val) if base.ndim else float(val)
    return out


def resolve(config: RigConfig) -> RigParams:
    """The parameters of the rig described by ``config`` (layers off fall back to the nominal model)."""
    vals = dict(DEFAULTS) if config.instance_seed is None else draw_instance(config.instance_seed)
    for k, v in config.overrides.items():
        vals[k] = _check_override(k, v)
    for k in ("mass_scale", "stiffness_scale", "damping_scale", "rest_offset", "supply_kpa"):
        v = getattr(config, k)
        if v is not None:
            vals[k] = v
    for k in ("hysteresis_torque", "sensor_noise_deg", "sample_hz", "delay_ms"):
        v = getattr(config, k)
        if v is not None:
            vals[k] = v
    joint = JointParams(**config.joint)
    if not config.l1_params:
        vals.update(
            mass_scale=1.0,
            stiffness_scale=1.0,
            damping_scale=1.0,
            gain_scale=1.0,
            coupling=(0.0, 0.0),
            alpha_fill=joint.alpha,
            alpha_vent=joint.alpha,
        )
    arr = {
        k: np.broadcast_to(np.asarray(vals[k], dtype=float), shape).copy()
        for k, shape in (
            ("stiffness_scale", (2,)),
            ("gain_scale", (4,)),
            ("coupling", (2,)),
            ("rest_offset", (2,)),
            ("creep_fractions", (2,)),
            ("creep_times_s", (2,)),
        )
    }
    vals.update(arr)
    vals["delay_ms"] = round(float(vals["delay_ms"]))
    return RigParams(config, joint, vals)
