"""The lab-side safety layer of a hardware run: always on, never bypassed by the controller.

What it does (configured by :class:`SafetyConfig`):

* every command is clamped to 8–400 kPa (NaN → 8 kPa), rate-limited (kPa/s against the last command sent) and
  passed through the soft joint limits: past ±``soft_joint_limit_rad`` on an axis the chamber that bends further
  that way is lowered to its antagonist's pressure (τ_u = c (p1 − p2), τ_v = c (p3 − p4)), so the joint can only
  be driven back; pressures are only ever lowered by this rule (venting is the safe direction);
* a state that is NaN/Inf, implausible or past the hard joint limit stops the run;
* the watchdog (no state for ``watchdog_s``), a controller silent ``hold_limit_s`` past the hold it asked for and the
  e-stop vent to ``safe_pressure_kpa`` and stop the run; a late command (deadline miss) holds the last safe one.

Each of these is a :class:`SafetyEvent` record. The timing parts live in :class:`core.hardware.plant.HardwarePlant`;
this module is pure logic, testable without a robot.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from core.state import P_MAX, P_MIN, Q_LIMIT, clamp_pressure

EventKind = Literal[
    "watchdog",
    "invalid_state",
    "joint_limit",
    "soft_limit",
    "deadline_miss",
    "controller_stalled",
    "plan_stale",
    "estop",
    "link_error",
]
#: Events that stop the run (the rest are warnings recorded alongside).
STOP_KINDS: frozenset[str] = frozenset(
    {"watchdog", "invalid_state", "joint_limit", "controller_stalled", "plan_stale", "estop", "link_error"}
)


class SafetyConfig(BaseModel):
    """Limits of the lab-side safety layer. Units: kPa, kPa/s, rad, s."""

    model_config = ConfigDict(extra="forbid")

    p_min: float = Field(P_MIN, ge=P_MIN, le=P_MAX, description="Lowest command (kPa); never below 8")
    p_max: float = Field(P_MAX, ge=P_MIN, le=P_MAX, description="Highest command (kPa); never above 400")
    max_rate_kpa_s: float = Field(
        20000.0, gt=0, description="Largest command change per second (kPa/s); 20000 = 400 kPa in 20 ms"
    )
    safe_pressure_kpa: tuple[float, float, float, float] = Field(
        (P_MIN, P_MIN, P_MIN, P_MIN), description="Vent command sent on every stop (kPa)"
    )
    watchdog_s: float = Field(0.1, gt=0, le=10, description="No state for this long → vent and stop")
    soft_joint_limit_rad: float = Field(Q_LIMIT, gt=0, description="Past it only commands driving back pass")
    hard_joint_limit_rad: float = Field(Q_LIMIT + 0.35, gt=0, description="Past it the run stops")
    chamber_pairs: tuple[tuple[int, int], tuple[int, int]] = Field(
        ((0, 1), (2, 3)),
        description="Per axis (u, v): (chamber bending it positive, chamber bending negative)",
    )
    deadline_slack_s: float = Field(0.01, ge=0, description="A command this late past its hold is a miss")
    hold_limit_s: float = Field(
        0.5, gt=0, description="No new command this long after the requested hold ended → vent, stop"
    )

    @field_validator("safe_pressure_kpa")
    @classmethod
    def _safe_in_range(cls, v: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        if any(not (P_MIN <= x <= P_MAX) for x in v):
            raise ValueError(f"safe_pressure_kpa must lie in {P_MIN:g}–{P_MAX:g} kPa")
        return v

    @model_validator(mode="after")
    def _ordered(self) -> SafetyConfig:
        if self.p_min > self.p_max:
            raise ValueError("p_min must not exceed p_max")
        if self.soft_joint_limit_rad > self.hard_joint_limit_rad:
            raise ValueError("soft_joint_limit_rad must not exceed hard_joint_limit_rad")
        return self


@dataclass(frozen=True)
class SafetyEvent:
    """A safety record. t_wall: epoch s; t_robot: robot clock (s) of the latest state, or None.

    ``command`` is the command sent in response (kPa), when one was.
    """

    kind: str
    reason: str
    t_wall: float = field(default_factory=time.time)
    t_robot: float | None = None
    stop: bool = False
    command: tuple[float, ...] | None = None
    detail: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["command"] = None if self.command is None else list(self.command)
        return d


class SafetyStop(RuntimeError):
    """Raised by a hardware plant once the safety layer has stopped the run; ``event`` says why."""

    def __init__(self, event: SafetyEvent) -> None:
        super().__init__(f"hardware run stopped ({event.kind}): {event.reason}")
        self.event = event


@dataclass
class CommandFilterResult:
    u: np.ndarray
    clamped: bool
    rate_limited: bool
    soft_limited: tuple[bool, bool]


class SafetyLayer:
    """Command filtering and state checks (no I/O, no clock of its own: callers pass ``now``, monotonic s)."""

    def __init__(self, config: SafetyConfig | None = None) -> None:
        self.config = config or SafetyConfig()
        self.last_u: np.ndarray | None = None
        self.last_t: float | None = None
        self.counts = {"commands": 0, "clamped": 0, "rate_limited": 0, "soft_limited": 0}

    @property
    def safe_command(self) -> np.ndarray:
        """The vent command (4,) kPa."""
        return clamp_pressure(np.asarray(self.config.safe_pressure_kpa, dtype=float))

    def reset(self) -> None:
        self.last_u = None
        self.last_t = None

    def filter_command(self, u: np.ndarray, now: float, q: np.ndarray | None) -> CommandFilterResult:
        """The command to send for the controller's ``u`` (4,) kPa at time ``now`` given the latest angles ``q``."""
        cfg = self.config
        raw = np.asarray(u, dtype=float).reshape(4)
        out = np.clip(clamp_pressure(raw), cfg.p_min, cfg.p_max)
        clamped = not np.array_equal(out, raw)
        rate_limited = False
        if self.last_u is not None and self.last_t is not None:
            max_step = cfg.max_rate_kpa_s * max(now - self.last_t, 0.0)
            limited = np.clip(out, self.last_u - max_step, self.last_u + max_step)
            rate_limited = not np.array_equal(limited, out)
            out = limited
        soft = [False, False]
        if q is not None and np.all(np.isfinite(q)):
            for axis, (pos, neg) in enumerate(cfg.chamber_pairs):
                if q[axis] >= cfg.soft_joint_limit_rad and out[pos] > out[neg]:
                    out[pos] = out[neg]
                    soft[axis] = True
                elif q[axis] <= -cfg.soft_joint_limit_rad and out[neg] > out[pos]:
                    out[neg] = out[pos]
                    soft[axis] = True
        out = np.clip(out, cfg.p_min, cfg.p_max)
        self.last_u, self.last_t = out.copy(), now
        self.counts["commands"] += 1
        self.counts["clamped"] += int(clamped)
        self.counts["rate_limited"] += int(rate_limited)
        self.counts["soft_limited"] += int(any(soft))
        return CommandFilterResult(out, clamped, rate_limited, (soft[0], soft[1]))

    def note_sent(self, u: np.ndarray, now: float) -> None:
        """Record a command sent outside :meth:`filter_command` (the vent), so rate limiting starts from it."""
        self.last_u, self.last_t = np.asarray(u, dtype=float).copy(), now

    def check_state(self, x: np.ndarray) -> tuple[str, str] | None:
        """``(kind, reason)`` if the state ``x`` (8,) must stop the run, else ``None``."""
        if not np.all(np.isfinite(x)):
            return "invalid_state", "non-finite value in the state"
        q = x[6:8]
        lim = self.config.hard_joint_limit_rad
        if np.any(np.abs(q) > lim):
            return "joint_limit", f"joint angle {np.max(np.abs(q)):.3f} rad past the hard limit {lim:.3f} rad"
        return None


def finite_or_none(v: float | None) -> float | None:
    return v if v is not None and math.isfinite(v) else None
