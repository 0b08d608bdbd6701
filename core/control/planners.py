"""The planner seam: one spec union and one factory for every sampling planner over a batched one-step model.

A planner spec is a typed, bounded config keyed by ``planner``: ``"nempc"`` (:class:`NEMPCConfig`, the paper's
genetic algorithm), ``"mppi"`` (:class:`~core.control.mppi.MPPIConfig`), ``"cem"`` (iCEM,
:class:`~core.control.cem.CEMConfig`) and ``"ps"`` (predictive sampling,
:class:`~core.control.predictive.PredictiveSamplingConfig`). A spec without the key is read as NEMPC, so the
bodies of earlier clients stay valid. :func:`make_planner` builds the planner a spec names over a model on a
device; every planner satisfies :class:`Planner` and shares the frame of :mod:`core.control.sampling` (knots,
bounds, cost, warm start). :func:`rollout_budget` / :func:`with_budget` count and set the compute budget
(sequences rolled out per step) so that planners are compared at equal budgets.
"""

from __future__ import annotations

from typing import Annotated, Any, Protocol

import numpy as np
import torch
from pydantic import Discriminator, Tag

from core.control.cem import CEMConfig
from core.control.config import NEMPCConfig
from core.control.mppi import MPPIConfig
from core.control.predictive import PredictiveSamplingConfig
from core.control.sampling import Plan


class Planner(Protocol):
    """What the closed loop and the live view need of a planner. x: (8,) measured state; goal: (T, 8) or (8,);
    u: (4,) kPa. ``config`` has ``control_dt``, ``dt``, ``horizon``."""

    config: Any

    def reset(self, x0: np.ndarray | None = None) -> None: ...

    def step(self, x_meas: np.ndarray, x_goal: np.ndarray) -> np.ndarray: ...

    @property
    def last_plan(self) -> Plan | None: ...

    @property
    def n_finite(self) -> int: ...

    @property
    def last_cost(self) -> float: ...

    def elite_angles(self, k: int = 4) -> np.ndarray | None: ...

    def generation_flops(self) -> float | None: ...

    def rollouts_per_step(self) -> int: ...


def planner_kind(value: Any) -> str:
    """The discriminator of :data:`PlannerSpec`: the ``planner`` key (missing: ``"nempc"``)."""
    if isinstance(value, dict):
        return str(value.get("planner", "nempc"))
    return str(getattr(value, "planner", "nempc"))


#: Every planner's config, keyed by ``planner``. Add a planner: its config class (with a ``planner: Literal[...]``
#: field), a member here, and its class in :data:`PLANNERS`.
PlannerSpec = Annotated[
    Annotated[NEMPCConfig, Tag("nempc")]
    | Annotated[MPPIConfig, Tag("mppi")]
    | Annotated[CEMConfig, Tag("cem")]
    | Annotated[PredictiveSamplingConfig, Tag("ps")],
    Discriminator(planner_kind),
]

#: planner key -> (config class, planner class taking ``(model, config, device)``).
PLANNERS: dict[str, tuple[type[Any], Any]] = {}


def _register_builtin() -> None:
    from core.control.cem import CEM
    from core.control.mppi import MPPI
    from core.control.nempc import NEMPC
    from core.control.predictive import PredictiveSampling

    PLANNERS.setdefault("nempc", (NEMPCConfig, NEMPC))
    PLANNERS.setdefault("mppi", (MPPIConfig, MPPI))
    PLANNERS.setdefault("cem", (CEMConfig, CEM))
    PLANNERS.setdefault("ps", (PredictiveSamplingConfig, PredictiveSampling))


def planner_config_classes() -> dict[str, type[Any]]:
    """planner key -> its config class (forms and the CLI list them)."""
    _register_builtin()
    return {k: v[0] for k, v in PLANNERS.items()}


def make_planner(spec: Any, model: Any, device: str | torch.device | None = None) -> Planner:
    """The planner ``spec`` names, over ``model`` (a batched one-step model) on ``device``."""
    _register_builtin()
    kind = planner_kind(spec)
    if kind not in PLANNERS:
        raise ValueError(f"planner: unknown planner {kind!r} (one of {', '.join(sorted(PLANNERS))})")
    cls = PLANNERS[kind][1]
    planner: Planner = cls(model, planner_config(spec), device)
    return planner


def planner_config(spec: Any) -> Any:
    """The validated config of ``spec`` (a config object or a dict keyed by ``planner``)."""
    _register_builtin()
    kind = planner_kind(spec)
    if kind not in PLANNERS:
        raise ValueError(f"planner: unknown planner {kind!r} (one of {', '.join(sorted(PLANNERS))})")
    cfg_cls = PLANNERS[kind][0]
    return spec if isinstance(spec, cfg_cls) else cfg_cls.model_validate(spec)


def rollout_budget(spec: Any) -> int:
    """Sequences a planner of ``spec`` rolls out per control step (× horizon one-step model evaluations)."""
    cfg = planner_config(spec)
    if isinstance(cfg, NEMPCConfig):
        return cfg.population
    if isinstance(cfg, CEMConfig):
        fresh, _, n_keep = cfg.counts()
        return sum(fresh) + cfg.iterations * n_keep
    return int(cfg.samples)


def with_budget(spec: Any, rollouts: int) -> Any:
    """``spec``'s config with its size field (population / samples) set so that :func:`rollout_budget` is as
    close to ``rollouts`` as the planner allows (CEM: the largest first-iteration count not above it, else the
    smallest above). Raises ValueError (naming the field) where the size would leave its bounds."""
    cfg = planner_config(spec)
    if rollouts < 1:
        raise ValueError("rollouts: must be ≥ 1")
    field = "population" if isinstance(cfg, NEMPCConfig) else "samples"
    if not isinstance(cfg, CEMConfig):
        return type(cfg).model_validate({**cfg.model_dump(), field: rollouts})
    # the budget grows monotonically with samples: bisect on it
    lo, hi = 4, 200_000

    def budget(n: int) -> int:
        return rollout_budget(cfg.model_copy(update={"samples": n}))

    if budget(lo) > rollouts:
        raise ValueError(f"rollouts: {rollouts} is below CEM's smallest budget {budget(lo)}")
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if budget(mid) <= rollouts:
            lo = mid
        else:
            hi = mid - 1
    return type(cfg).model_validate({**cfg.model_dump(), "samples": lo})
