"""The planners' configuration: the fields every sampling planner shares (:class:`SamplingConfig`) and NEMPC's
(:class:`NEMPCConfig`); one typed, bounded, documented definition reused by the CLI, the REST API and the GUI."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from core.state import DT_MODEL, P_MAX, P_MIN

#: A planner's model arithmetic (``NEMPCConfig.precision``).
Precision = Literal["float32", "bfloat16", "auto"]

#: The paper's weights on the state error (pressures 0, velocities light, angles heavy), see nempc.md.
DEFAULT_Q: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.1, 0.1, 50.0, 50.0)


class SamplingConfig(BaseModel):
    """The fields every sampling planner shares with :class:`~core.control.config.NEMPCConfig` (same names,
    defaults, bounds and meaning). Units: s, kPa, rad; weights act on raw units (kPa, rad/s, rad).

    Cost (Eq. 7): ``J = Σ_{t=1}^{T-1} e_tᵀ Q e_t + Σ_{t=0}^{T-1} Δu_tᵀ R Δu_t + e_Tᵀ Q_f e_T`` (+ state-bound penalty).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    horizon: int = Field(5, ge=1, le=200, description="Model steps in the prediction horizon (T).")
    dt: float = Field(DT_MODEL, gt=0, le=1.0, description="Model step (s); must equal the model's dt.")
    control_dt: float = Field(
        0.01, gt=0, le=1.0, description="Control period (s): 0.01 = 100 Hz (the paper)."
    )
    knots: int = Field(
        1,
        ge=1,
        le=200,
        description="Knot points per sequence, linearly (convexly) interpolated; 1 = constant.",
    )
    q: tuple[float, ...] = Field(DEFAULT_Q, description="Diagonal of Q (8), state order [p×4, u̇, v̇, u, v].")
    q_final: tuple[float, ...] | None = Field(None, description="Diagonal of Q_f (8); None = qf_scale · Q.")
    qf_scale: float = Field(5.0, ge=0, le=1e6, description="Q_f = qf_scale · Q when q_final is None.")
    r: tuple[float, ...] = Field((1e-4,) * 4, description="Diagonal of R (4) on Δu (kPa⁻²).")
    u_min: float = Field(P_MIN, ge=P_MIN, le=P_MAX, description="Lower input bound (kPa).")
    u_max: float = Field(P_MAX, ge=P_MIN, le=P_MAX, description="Upper input bound (kPa).")
    angle_limit: float = Field(
        1.55, gt=0, le=3.2, description="State bound |u|, |v| ≤ limit (rad), a penalty."
    )
    velocity_limit: float = Field(30.0, gt=0, le=1e3, description="State bound |u̇|, |v̇| (rad/s), a penalty.")
    bound_weight: float = Field(1e3, ge=0, le=1e9, description="Weight of the squared state-bound violation.")
    precision: Precision = Field(
        "float32",
        description="Model arithmetic; bfloat16 runs the model under autocast, state in float32; auto picks "
        "bfloat16 only where it is native (AMX / AVX512-BF16 CPU, CUDA with bf16) and faster in a short probe at "
        "equal quality, else float32. The planner's config then names the one that ran.",
    )
    fuse: bool = Field(
        True,
        description="Roll out pairs of the public architecture's nets (N_sim + N_err) through one fused, padded "
        "inference path (same result up to float rounding; faster).",
    )
    seed: int = Field(0, ge=0, description="Seed of every random draw of the planner (reset reseeds).")

    @model_validator(mode="after")
    def _check_shared(self) -> SamplingConfig:
        if len(self.q) != 8:
            raise ValueError("q: needs 8 values")
        if self.q_final is not None and len(self.q_final) != 8:
            raise ValueError("q_final: needs 8 values")
        if len(self.r) != 4:
            raise ValueError("r: needs 4 values")
        if any(w < 0 for w in (*self.q, *(self.q_final or ()), *self.r)):
            raise ValueError("q, q_final, r: weights must be ≥ 0")
        if self.u_min >= self.u_max:
            raise ValueError("u_min: must be below u_max")
        if self.knots > self.horizon:
            raise ValueError("knots: at most horizon")
        return self

    @property
    def q_final_diag(self) -> tuple[float, ...]:
        """The diagonal of Q_f actually used."""
        return self.q_final if self.q_final is not None else tuple(self.qf_scale * w for w in self.q)


class NEMPCConfig(SamplingConfig):
    """Settings of one NEMPC controller: the shared fields of :class:`SamplingConfig` (horizon, rates, knots, cost,
    bounds, precision, seed) and the genetic algorithm's own. Units: s, kPa, rad.

    e_t = x_t − x_goal,t, Δu_t = u_t − u_{t−1} with u_{−1} the last applied command.
    """

    planner: Literal["nempc"] = Field("nempc", description="The planner kind (the planner spec's key).")
    population: int = Field(1500, ge=8, le=200_000, description="Candidate input sequences per generation.")
    elite_fraction: float = Field(0.2, gt=0, lt=1, description="Parents kept by elitism (fraction).")
    stranger_fraction: float = Field(0.1, ge=0, lt=1, description="Fresh uniform random members (fraction).")
    p_mutate: float = Field(0.5, ge=0, le=1, description="Probability that a child is mutated.")
    sigma: float = Field(8.0, ge=0, le=400, description="Mutation noise half-width (kPa), uniform (−σ, σ).")

    @model_validator(mode="after")
    def _check(self) -> NEMPCConfig:
        if self.elite_fraction + self.stranger_fraction >= 1:
            raise ValueError("elite_fraction: elite_fraction + stranger_fraction must be < 1")
        return self

    def counts(self) -> tuple[int, int, int]:
        """(elites, children, strangers) per generation; elites ≥ 2, children ≥ 1, strangers ≥ 1 (the last
        stranger slot holds the last applied input)."""
        n_elite = max(2, round(self.elite_fraction * self.population))
        n_stranger = max(
            1, min(self.population - n_elite - 1, round(self.stranger_fraction * self.population))
        )
        return n_elite, self.population - n_elite - n_stranger, n_stranger
