"""Angle references for closed-loop experiments: steps (explicit or seeded random), sines, ramps.

A reference gives the target angles q_ref(t) = (u, v) in rad and, for the controller, the goal state over the
horizon: constant at q_ref(t) with zero velocity (the paper), or previewed along the horizon (q_ref and its
derivative at t + (i+1)·dt, beyond the paper). Each reference has *segments* (start times): every step of a step
reference starts one; a sine or ramp is one segment. The ITAE is computed per segment and summed.

Specs are pydantic models (one definition for the CLI, the REST API and the GUI): :func:`make_reference`.
Every spec is bounded: numbers finite, at most :data:`MAX_TARGETS` targets and at most :data:`MAX_DURATION_S`
seconds in all (a step reference's length is its targets × ``hold_s``: an experiment without ``duration_s`` runs
that long), amplitudes within the joint's range, frequencies and periods positive.
"""

from __future__ import annotations

import abc
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictInt, model_validator

from core.state import ANGLES, N_STATE, VELOCITIES

#: Longest reference (s), derived lengths included (targets × hold_s).
MAX_DURATION_S = 3600.0
#: Most step targets of one reference.
MAX_TARGETS = 10_000
#: Largest angle a reference may ask for (rad), offsets and amplitudes together.
MAX_ANGLE = 3.2
#: Draws of random_steps before it gives up on min_jump (never reached with min_jump <= bound).
MAX_DRAWS_PER_TARGET = 10_000


class Reference(abc.ABC):
    """A target for the joint angles over ``[0, duration]`` seconds."""

    duration: float
    kind: str = "reference"

    @abc.abstractmethod
    def angles(self, t: np.ndarray) -> np.ndarray:
        """q_ref at times ``t`` (N,) s → (N, 2) rad."""

    def velocities(self, t: np.ndarray) -> np.ndarray:
        """dq_ref/dt at ``t`` (N,) → (N, 2) rad/s (central differences; 0 for steps)."""
        h = 1e-4
        return (self.angles(t + h) - self.angles(t - h)) / (2 * h)

    def segments(self) -> np.ndarray:
        """Start times (S,) s of the reference's segments (steps); the ITAE restarts its clock at each."""
        return np.zeros(1)

    def goal(self, t: float, horizon: int, dt: float, *, preview: bool = False) -> np.ndarray:
        """The controller's goal at time t: (8,) constant (``preview=False``) or (horizon, 8) previewed.

        Pressure entries are 0 (their weight in Q is 0); velocities 0 when constant, dq_ref/dt when previewed.
        """
        if not preview:
            g = np.zeros(N_STATE)
            g[ANGLES] = self.angles(np.array([t]))[0]
            return g
        ts = t + dt * np.arange(1, horizon + 1)
        g = np.zeros((horizon, N_STATE))
        g[:, ANGLES] = self.angles(ts)
        g[:, VELOCITIES] = self.velocities(ts)
        return g

    def describe(self) -> dict[str, object]:
        return {"kind": self.kind, "duration": self.duration}


class StepReference(Reference):
    """Piecewise-constant targets, each held ``hold_s`` seconds. targets: (S, 2) rad."""

    kind = "steps"

    def __init__(self, targets: np.ndarray | list[list[float]], hold_s: float) -> None:
        self.targets = np.asarray(targets, dtype=float).reshape(-1, 2)
        if len(self.targets) == 0 or hold_s <= 0:
            raise ValueError("steps: need at least one target and hold_s > 0")
        self.hold_s = float(hold_s)
        self.duration = self.hold_s * len(self.targets)

    def angles(self, t: np.ndarray) -> np.ndarray:
        i = np.clip(
            np.floor(np.asarray(t, dtype=float) / self.hold_s + 1e-9).astype(int), 0, len(self.targets) - 1
        )
        return self.targets[i]

    def velocities(self, t: np.ndarray) -> np.ndarray:
        return np.zeros((np.asarray(t).size, 2))

    def segments(self) -> np.ndarray:
        return self.hold_s * np.arange(len(self.targets))

    def describe(self) -> dict[str, object]:
        return {"kind": self.kind, "targets": self.targets.tolist(), "hold_s": self.hold_s}


def random_steps(
    n: int, hold_s: float, seed: int, bound: float = 1.0, min_jump: float = 0.3
) -> StepReference:
    """``n`` targets uniform in [−bound, bound]² (rad), consecutive targets at least ``min_jump`` apart, seeded."""
    rng = np.random.default_rng(seed)
    targets: list[np.ndarray] = []
    draws = 0
    while len(targets) < n:
        draws += 1
        if draws > MAX_DRAWS_PER_TARGET * n:
            raise ValueError("min_jump: too large for bound (consecutive targets cannot be that far apart)")
        q = rng.uniform(-bound, bound, 2)
        if not targets or np.linalg.norm(q - targets[-1]) >= min_jump:
            targets.append(q)
    return StepReference(np.array(targets), hold_s)


class SineReference(Reference):
    """q_ref = offset + amplitude · sin(2π f t + phase) per axis (rad, Hz)."""

    kind = "sine"

    def __init__(
        self,
        amplitude: tuple[float, float],
        frequency_hz: tuple[float, float],
        duration: float,
        phase: tuple[float, float] = (0.0, 0.0),
        offset: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.amplitude, self.frequency_hz = np.array(amplitude), np.array(frequency_hz)
        self.phase, self.offset = np.array(phase), np.array(offset)
        self.duration = float(duration)

    def angles(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float).reshape(-1, 1)
        return self.offset + self.amplitude * np.sin(2 * np.pi * self.frequency_hz * t + self.phase)

    def velocities(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float).reshape(-1, 1)
        w = 2 * np.pi * self.frequency_hz
        return self.amplitude * w * np.cos(w * t + self.phase)

    def describe(self) -> dict[str, object]:
        return {
            "kind": self.kind,
            "amplitude": self.amplitude.tolist(),
            "frequency_hz": self.frequency_hz.tolist(),
            "phase": self.phase.tolist(),
            "offset": self.offset.tolist(),
            "duration": self.duration,
        }


class RampReference(Reference):
    """Triangle waves: linear ramps between −amplitude and +amplitude per axis, starting at 0 going up."""

    kind = "ramp"

    def __init__(
        self, amplitude: tuple[float, float], period_s: tuple[float, float], duration: float
    ) -> None:
        self.amplitude, self.period_s = np.array(amplitude), np.array(period_s)
        self.duration = float(duration)

    def angles(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float).reshape(-1, 1)
        phase = (t / self.period_s + 0.25) % 1.0  # 0 at the trough; shifted so q(0) = 0 rising
        tri = np.where(phase < 0.5, 4 * phase - 1, 3 - 4 * phase)
        return self.amplitude * tri

    def describe(self) -> dict[str, object]:
        return {
            "kind": self.kind,
            "amplitude": self.amplitude.tolist(),
            "period_s": self.period_s.tolist(),
            "duration": self.duration,
        }


# ---------------------------------------------------------------------- specs (pydantic)
class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


Angle = Annotated[float, Field(ge=-MAX_ANGLE, le=MAX_ANGLE)]
Hold = Annotated[float, Field(gt=0, le=MAX_DURATION_S, description="s")]
Duration = Annotated[float, Field(gt=0, le=MAX_DURATION_S, description="s")]


def _check_length(n: int, hold_s: float) -> None:
    if n * hold_s > MAX_DURATION_S:
        raise ValueError(
            f"hold_s: targets × hold_s must be at most {MAX_DURATION_S:g} s (got {n * hold_s:g} s)"
        )


class StepsSpec(_Spec):
    """Explicit step targets [[u, v], ...] (rad), each held hold_s seconds (at most 3600 s in all)."""

    kind: Literal["steps"] = "steps"
    targets: list[tuple[Angle, Angle]] = Field(min_length=1, max_length=MAX_TARGETS)
    hold_s: Hold = 4.0

    @model_validator(mode="after")
    def _bounded(self) -> StepsSpec:
        _check_length(len(self.targets), self.hold_s)
        return self


class RandomStepsSpec(_Spec):
    """n random step targets uniform in [−bound, bound]² rad, seeded (at most 3600 s in all)."""

    kind: Literal["random_steps"] = "random_steps"
    n: StrictInt = Field(8, ge=1, le=MAX_TARGETS)
    hold_s: Hold = 4.0
    seed: StrictInt = Field(0, ge=0, le=2**31 - 1)
    bound: float = Field(1.0, gt=0, le=1.6)
    min_jump: float = Field(0.3, ge=0, le=3.0, description="rad; at most bound")

    @model_validator(mode="after")
    def _bounded(self) -> RandomStepsSpec:
        _check_length(self.n, self.hold_s)
        if self.min_jump > self.bound:
            raise ValueError("min_jump: must be at most bound (else the draw may never end)")
        return self


def _check_amplitude(amplitude: tuple[float, float], offset: tuple[float, float]) -> None:
    if any(abs(a) + abs(o) > MAX_ANGLE for a, o in zip(amplitude, offset, strict=True)):
        raise ValueError(f"amplitude: |offset| + |amplitude| must be at most {MAX_ANGLE} rad")


class SineSpec(_Spec):
    """Sines per axis (rad, Hz, s)."""

    kind: Literal["sine"] = "sine"
    amplitude: tuple[Angle, Angle] = (0.6, 0.6)
    frequency_hz: tuple[float, float] = Field((0.1, 0.15), description="Hz, each in [0, 50]")
    phase: tuple[float, float] = Field((0.0, 1.5707963267948966), description="rad, each within ±2π")
    offset: tuple[Angle, Angle] = (0.0, 0.0)
    duration: Duration = 20.0

    @model_validator(mode="after")
    def _bounded(self) -> SineSpec:
        _check_amplitude(self.amplitude, self.offset)
        if any(not 0 <= f <= 50 for f in self.frequency_hz):
            raise ValueError("frequency_hz: each must lie in [0, 50] Hz")
        if any(abs(p) > 2 * np.pi for p in self.phase):
            raise ValueError("phase: each must lie within ±2π rad")
        return self


class RampSpec(_Spec):
    """Triangle-wave ramps per axis (rad, s)."""

    kind: Literal["ramp"] = "ramp"
    amplitude: tuple[Angle, Angle] = (0.6, 0.6)
    period_s: tuple[float, float] = Field((10.0, 14.0), description="s, each in [0.02, 3600]")
    duration: Duration = 20.0

    @model_validator(mode="after")
    def _bounded(self) -> RampSpec:
        if any(not 0.02 <= p <= MAX_DURATION_S for p in self.period_s):
            raise ValueError("period_s: each must lie in [0.02, 3600] s")
        return self


ReferenceSpec = Annotated[StepsSpec | RandomStepsSpec | SineSpec | RampSpec, Field(discriminator="kind")]


def make_reference(spec: ReferenceSpec | dict[str, object]) -> Reference:
    """Build a :class:`Reference` from a spec model or dict (validated; raises pydantic.ValidationError)."""
    from pydantic import TypeAdapter

    s = TypeAdapter(ReferenceSpec).validate_python(spec) if isinstance(spec, dict) else spec
    if isinstance(s, StepsSpec):
        return StepReference(np.array(s.targets, dtype=float), s.hold_s)
    if isinstance(s, RandomStepsSpec):
        return random_steps(s.n, s.hold_s, s.seed, s.bound, s.min_jump)
    if isinstance(s, SineSpec):
        return SineReference(s.amplitude, s.frequency_hz, s.duration, s.phase, s.offset)
    return RampReference(s.amplitude, s.period_s, s.duration)
