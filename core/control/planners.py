"""The planner seam: one spec union and one factory for every sampling planner over a batched one-step model.

A planner spec is a typed, bounded config keyed by ``planner`` (``"nempc"``: :class:`NEMPCConfig`, the paper's
genetic algorithm). A spec without the key is read as NEMPC, so the bodies of earlier clients stay valid.
:func:`make_planner` builds the planner a spec names over a model on a device; every planner satisfies
:class:`Planner`.
"""

from __future__ import annotations

from typing import Annotated, Any, Protocol

import numpy as np
import torch
from pydantic import Discriminator, Tag

from core.control.config import NEMPCConfig


class Planner(Protocol):
    """What the closed loop needs of a planner. x: (8,) measured state; goal: (T+1, 8) or (8,); u: (4,) kPa."""

    config: Any

    def reset(self, x0: np.ndarray | None = None) -> None: ...

    def step(self, x_meas: np.ndarray, x_goal: np.ndarray) -> np.ndarray: ...


def planner_kind(value: Any) -> str:
    """The discriminator of :data:`PlannerSpec`: the ``planner`` key (missing: ``"nempc"``)."""
    if isinstance(value, dict):
        return str(value.get("planner", "nempc"))
    return str(getattr(value, "planner", "nempc"))


#: Every planner's config, keyed by ``planner``. Add a planner: its config class (with a ``planner: Literal[...]``
#: field), a member here, and its class in :data:`PLANNERS`.
PlannerSpec = Annotated[
    Annotated[NEMPCConfig, Tag("nempc")],
    Discriminator(planner_kind),
]

#: planner key -> (config class, planner class taking ``(model, config, device)``).
PLANNERS: dict[str, tuple[type[Any], Any]] = {}


def _register_builtin() -> None:
    from core.control.nempc import NEMPC

    PLANNERS.setdefault("nempc", (NEMPCConfig, NEMPC))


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
    cfg_cls, cls = PLANNERS[kind]
    cfg = spec if isinstance(spec, cfg_cls) else cfg_cls.model_validate(spec)
    planner: Planner = cls(model, cfg, device)
    return planner
