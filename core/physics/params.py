"""Parameters of the analytical continuum-joint model (defaults: the table of physics.md, the paper's values)."""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, field_validator


class JointParams(BaseModel):
    """Physical parameters of the joint. SI units, torque gain in N·m/kPa.

    ``gravity_dir`` is the unit direction of gravity in the base frame (the joint points along +z when straight):
    (0, 0, −1) is the upright mounting of the paper; (0, 0, 1) hangs the joint down.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    # Finite (no NaN / ±inf, 1e999 included), positive where a zero is unphysical, bounded to what a lab joint
    # can be (so that a request cannot make the integration meaningless or its cost unbounded).
    m: float = Field(2.0, gt=0, le=1000, description="mass (kg)")
    h: float = Field(0.21, gt=0, le=10, description="joint length (m)")
    r: float = Field(0.16, gt=0, le=10, description="disk radius (m)")
    k_s: float = Field(36.0, ge=0, le=1e5, description="stiffness K_s (N·m/rad), both axes")
    k_d: float = Field(2.25, ge=0, le=1e4, description="damping K_d (N·m·s/rad), both axes")
    alpha: float = Field(20.0, gt=0, le=1e4, description="pressure rate α (1/s), all chambers")
    k_prs: float = Field(0.15, ge=0, le=100, description="torque per pressure difference c (N·m/kPa)")
    g0: float = Field(9.81, ge=0, le=100, description="gravitational acceleration (m/s²)")
    gravity_dir: tuple[float, float, float] = Field((0.0, 0.0, -1.0), description="unit gravity direction")

    @field_validator("gravity_dir")
    @classmethod
    def _unit(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        n = math.sqrt(sum(c * c for c in v))
        if not n > 0 or not math.isfinite(n):
            raise ValueError("gravity_dir must be a non-zero finite vector")
        return (v[0] / n, v[1] / n, v[2] / n)

    @property
    def upright(self) -> bool:
        """True for the paper's mounting (gravity along −z)."""
        return self.gravity_dir == (0.0, 0.0, -1.0)

    def mass_at_zero(self) -> float:
        """M(0) = m (h²/20 + r²/12) (kg·m²)."""
        return self.m * (self.h**2 / 20 + self.r**2 / 12)

    def static_gain(self) -> float:
        """Small-angle static gain c / (k − m g₀ h/12) (rad/kPa) for the upright mounting."""
        return self.k_prs / (self.k_s - self.m * self.g0 * self.h / 12)
