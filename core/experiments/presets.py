"""The presets: one :class:`Preset` object per name (``smoke``, ``quick``, ``paper``) with everything a
reproduce of that size needs: dataset sizes, the surrogate's and the error model's training configs, the planner
spec (the same controller for every model) and the references.

- ``smoke``: seconds, for tests and CI; its numbers mean nothing;
- ``quick``: a CPU in minutes (population 400 at 50 Hz);
- ``paper``: the paper's sizes (Table 1 networks, population 1500 at 100 Hz), for a GPU workstation.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from core.control.config import NEMPCConfig
from core.data.presets import DATASET_PRESETS, PresetName
from core.experiments.references import RampSpec, RandomStepsSpec, ReferenceSpec, SineSpec
from core.learning.config import ERROR_PRESETS, SURROGATE_PRESETS, TrainConfig

__all__ = ["PRESETS", "Preset", "PresetName", "get_preset"]


class Preset(BaseModel):
    """One preset (module docstring). Units: s, rad; the planner's in its config."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    name: PresetName
    datasets: dict[str, tuple[int, float]] = Field(description="(runs, duration_s) per plant kind")
    surrogate: TrainConfig = Field(description="N_sim's training config")
    error: TrainConfig = Field(description="N_err's training config")
    planner: NEMPCConfig = Field(description="The planner every closed-loop experiment uses")
    n_steps: int = Field(ge=1, le=1000, description="Random step targets in the step reference.")
    hold_s: float = Field(gt=0, le=600, description="Hold time of each step (s).")
    step_bound: float = Field(1.0, gt=0, le=1.6, description="Step targets uniform in ±bound rad.")
    wave_s: float = Field(gt=0, le=3600, description="Duration of the sine and ramp references (s).")
    eval_runs: int = Field(
        2,
        ge=0,
        le=100,
        description="Held-out runs per plant for the open-loop checks (0: the training runs).",
    )
    eval_s: float = Field(gt=0, le=3600, description="Duration of each held-out run (s).")
    hybrid: bool = Field(True, description="Also train and run analytical + N_err (beyond the paper).")
    hybrid_dt_sim: float = Field(
        0.005, gt=0, le=0.02, description="RK4 step (s) of the analytical base inside the hybrid model."
    )
    error_history: int = Field(
        1,
        ge=1,
        le=10,
        description="k > 1: also train N_err on the last k states (beyond the paper) and compare it with the "
        "paper's N_err (k = 1).",
    )
    meaningless: bool = Field(False, description="The numbers mean nothing (smoke).")
    default_planner: Literal["nempc", "mppi", "cem", "ps"] = Field(
        "nempc",
        description="The planner that measured best on the rig at this preset's budget (docs/control.md, planners "
        "compared); Table 2's own rows stay the paper's NEMPC.",
    )

    # the planner's main settings, read-only (forms and tables show them)
    @property
    def population(self) -> int:
        return self.planner.population

    @property
    def horizon(self) -> int:
        return self.planner.horizon

    @property
    def knots(self) -> int:
        return self.planner.knots

    @property
    def control_dt(self) -> float:
        return self.planner.control_dt

    def with_(self, **changes: Any) -> Preset:
        """This preset with ``changes`` (validated)."""
        return Preset.model_validate({**self.model_dump(), **changes})

    def planner_for(self, seed: int) -> NEMPCConfig:
        """The planner with its seed."""
        return NEMPCConfig.model_validate({**self.planner.model_dump(), "seed": seed})

    def default_planner_for(self, seed: int) -> Any:
        """The :attr:`default_planner` with this preset's horizon, knots, rates, cost and bounds and its seed, sized
        to the preset's rollout budget (:func:`core.control.planners.with_budget`; NEMPC: :meth:`planner_for`)."""
        from core.control.planners import planner_config_classes, with_budget

        base = self.planner_for(seed)
        if self.default_planner == "nempc":
            return base
        cls = planner_config_classes()[self.default_planner]
        shared = {k: v for k, v in base.model_dump().items() if k in cls.model_fields and k != "planner"}
        return with_budget(cls.model_validate({**shared, "planner": self.default_planner}), self.population)

    def references(self, seed: int) -> dict[str, ReferenceSpec]:
        """Seeded random steps, sines and ramps (triangle waves)."""
        return {
            "steps": RandomStepsSpec(n=self.n_steps, hold_s=self.hold_s, seed=seed, bound=self.step_bound),
            "sine": SineSpec(amplitude=(0.6, 0.6), frequency_hz=(0.1, 0.15), duration=self.wave_s,
                             phase=(0.0, math.pi / 2)),
            "ramp": RampSpec(amplitude=(0.6, 0.6), period_s=(self.wave_s / 2, self.wave_s / 1.5),
                             duration=self.wave_s),
        }  # fmt: skip


def _preset(name: PresetName, planner: dict[str, Any], **fields: Any) -> Preset:
    return Preset(
        name=name,
        datasets=DATASET_PRESETS[name],
        surrogate=SURROGATE_PRESETS[name],
        error=ERROR_PRESETS[name],
        planner=NEMPCConfig.model_validate(planner),
        **fields,
    )


PRESETS: dict[str, Preset] = {
    "smoke": _preset(
        "smoke",
        {"population": 48, "control_dt": 0.02},
        n_steps=2,
        hold_s=1.0,
        wave_s=2.0,
        eval_runs=0,
        eval_s=3.0,
        hybrid=False,
        error_history=3,
        meaningless=True,
    ),
    "quick": _preset(
        "quick",
        {"population": 400, "control_dt": 0.02},
        n_steps=8,
        hold_s=4.0,
        wave_s=20.0,
        eval_s=30.0,
        hybrid=False,
        error_history=5,
        # MPPI measured best with the combined model on the default rig at 400 rollouts per step (docs/control.md)
        default_planner="mppi",
    ),
    "paper": _preset(
        "paper",
        {"population": 1500, "control_dt": 0.01},
        n_steps=12,
        hold_s=4.0,
        wave_s=40.0,
        eval_s=60.0,
        error_history=3,
    ),
}


def get_preset(name: str) -> Preset:
    """The preset ``name``; ValueError naming it otherwise."""
    if name not in PRESETS:
        raise ValueError(f"preset: {name!r} is not one of {', '.join(PRESETS)}")
    return PRESETS[name]
