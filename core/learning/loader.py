"""The one model loader: a :data:`ModelRef` names a controller (or plant) model; :func:`load_model` loads it.

Kinds of reference (``kind``):
- ``record``: a model recorded by the service, by id (``{"kind": "record", "id": 3}``); the caller resolves the
  id to its bundle directory (``resolve_record``), so core never touches the database;
- ``bundle``: a bundle directory on this machine (``{"kind": "bundle", "path": "out/models/combined"}``); the CLI
  and Python only: a REST body never names a server path;
- ``paper``: the paper's published networks (``{"kind": "paper", "net": "combined"}``: N_sim + N_err, the best
  public model of the real robot; ``"surrogate"``: N_sim alone), from the configured ``paper_dir``;
- ``analytical``: the batched analytical model (``{"kind": "analytical"}``; ``dt_sim`` its inner RK4 step).

A hybrid model (N_err on top of the analytical model) is a recorded model or a bundle like any other.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from core.physics.params import JointParams
from core.state import DT_SIM


class _Ref(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class RecordModelRef(_Ref):
    """A model record of the service, by id."""

    kind: Literal["record"] = "record"
    id: int = Field(ge=1, le=2**53, description="The model record's id")


class BundleModelRef(_Ref):
    """A bundle directory on this machine (CLI and Python only)."""

    kind: Literal["bundle"] = "bundle"
    path: str = Field(min_length=1, max_length=4096, description="The bundle directory")


class PaperModelRef(_Ref):
    """The paper's published networks (Johnson et al. 2021, tsor13/DL-MPC)."""

    kind: Literal["paper"] = "paper"
    net: Literal["surrogate", "combined"] = Field(
        "combined", description="combined: N_sim + N_err (the real robot); surrogate: N_sim alone"
    )


class AnalyticalModelRef(_Ref):
    """The analytical model as a batched one-step model at 0.02 s."""

    kind: Literal["analytical"] = "analytical"
    dt_sim: float = Field(DT_SIM, gt=0, le=0.02, description="Inner RK4 step (s)")
    params: JointParams = Field(default_factory=JointParams, description="The joint's parameters (SI)")


#: A reference to a model, keyed by ``kind``.
ModelRef = Annotated[
    RecordModelRef | BundleModelRef | PaperModelRef | AnalyticalModelRef, Field(discriminator="kind")
]


def parse_model_text(text: str) -> dict[str, Any]:
    """The CLI's short forms: ``analytical``, ``paper:combined`` / ``paper:surrogate`` (also ``dlmpc:*``),
    ``record:ID`` (also ``model:ID``), or a bundle directory. JSON objects are the caller's to parse."""
    head, _, tail = text.partition(":")
    if text == "analytical":
        return {"kind": "analytical"}
    if head in ("paper", "dlmpc") and tail in ("surrogate", "combined"):
        return {"kind": "paper", "net": tail}
    if head in ("record", "model") and tail.isdigit():
        return {"kind": "record", "id": int(tail)}
    return {"kind": "bundle", "path": text}


def describe_model_ref(ref: Any) -> str:
    """A short label for people: ``model 3``, ``paper combined``, ``analytical``, ``bundle DIR``."""
    if isinstance(ref, RecordModelRef):
        return f"model {ref.id}"
    if isinstance(ref, PaperModelRef):
        return f"paper {ref.net}"
    if isinstance(ref, BundleModelRef):
        return f"bundle {ref.path}"
    return "analytical"


def load_model(
    ref: Any,
    *,
    device: str = "cpu",
    resolve_record: Callable[[int], Path] | None = None,
    paper_dir: Path | None = None,
) -> Any:
    """Load the model ``ref`` names as a batched one-step model (``.dt``, ``.step(x (B, 8), u (B, 4))``) in eval
    mode on ``device``. Raises ValueError / FileNotFoundError naming what is missing."""
    if isinstance(ref, AnalyticalModelRef):
        from core.physics.model import AnalyticalStepModel

        return AnalyticalStepModel(ref.params, dt_sim=ref.dt_sim).to(device)
    if isinstance(ref, PaperModelRef):
        from core.learning.dlmpc import load_dlmpc

        if paper_dir is None:
            raise ValueError("model: the paper's networks are not configured here (paper_dir)")
        return load_dlmpc(Path(paper_dir), with_error=ref.net == "combined", device=device)
    from core.learning.bundle import load_bundle

    if isinstance(ref, RecordModelRef):
        if resolve_record is None:
            raise ValueError(f"model.id: model {ref.id} cannot be resolved here (no records)")
        return load_bundle(resolve_record(ref.id), device=device)
    if isinstance(ref, BundleModelRef):
        path = Path(ref.path)
        if not path.is_dir():
            raise FileNotFoundError(f"model.path: {path} is not a bundle directory")
        return load_bundle(path, device=device)
    raise ValueError(f"model: not a model reference: {ref!r}")
