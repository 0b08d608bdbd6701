"""The one plant factory: a registry of plant kinds, each a typed spec and a builder, filled from above.

Every plant kind registers itself where it is defined: ``analytical`` and ``rig`` here in ``core.plants``,
``learned`` in :mod:`core.learning.plant` (a learned model as a plant), ``hardware`` in :mod:`core.hardware.spec`
(a robot over UDP or ROS 2). Nothing at the bottom of ``core`` imports a higher layer: a caller that needs every
kind imports :mod:`core.experiments.spec`, whose :data:`~core.experiments.spec.PlantSpec` union is built from the
registered specs.

A spec is a pydantic model with a ``plant`` field naming its kind; a plain dict with the same fields is validated
against the registered spec class first. A spec class may offer ``simulate_runs`` (batched open-loop runs, used
by dataset generation); every other plant is stepped through the :class:`~core.plants.base.Plant` interface.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from core.plants.base import Plant


@dataclass(frozen=True)
class PlantContext:
    """What a builder may need beyond the spec, set by the caller (the service from its settings, never from a
    request): where record ids and the paper's networks resolve, where a robot's e-stop registry and safety event
    log live."""

    resolve_record: Callable[[int], Path] | None = None
    paper_dir: Path | None = None
    estop_registry_dir: Path | None = None
    event_log: Path | None = None


@dataclass(frozen=True)
class PlantKind:
    """One registered plant kind: its spec class and the builder ``build(spec, context) -> Plant``."""

    name: str
    spec: type[BaseModel]
    build: Callable[[Any, PlantContext], Plant]


_KINDS: dict[str, PlantKind] = {}


def register_plant(name: str, spec: type[BaseModel], build: Callable[[Any, PlantContext], Plant]) -> None:
    """Register (or replace) the plant kind ``name``."""
    _KINDS[name] = PlantKind(name, spec, build)


def plant_kinds() -> tuple[str, ...]:
    """The registered kinds, in registration order."""
    return tuple(_KINDS)


def plant_kind_of(spec: BaseModel | dict[str, Any]) -> str:
    """The ``plant`` key of a spec (model or dict)."""
    kind = spec.get("plant") if isinstance(spec, dict) else getattr(spec, "plant", None)
    return str(kind)


def validate_plant_spec(spec: BaseModel | dict[str, Any]) -> BaseModel:
    """``spec`` as its kind's typed spec. Raises ValueError naming an unknown kind, or pydantic's
    ValidationError (a ValueError) naming a bad field."""
    kind = plant_kind_of(spec)
    if kind not in _KINDS:
        raise ValueError(f"plant: unknown plant kind {kind!r} (one of {', '.join(_KINDS)})")
    cls = _KINDS[kind].spec
    if isinstance(spec, cls):
        return spec
    data = spec.model_dump() if isinstance(spec, BaseModel) else spec
    return cls.model_validate(data)


def make_plant(spec: BaseModel | dict[str, Any], context: PlantContext | None = None) -> Plant:
    """Build the plant ``spec`` describes (see the module docstring)."""
    typed = validate_plant_spec(spec)
    return _KINDS[plant_kind_of(typed)].build(typed, context or PlantContext())
