"""Bodies and answers of /models."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, model_validator

from app.api.schemas.common import Overrides, Preset, RecordId, RecordMeta, RecordPublic, Seed


class ModelCreate(RecordMeta):
    """Train a surrogate N_sim (``kind = surrogate``, Algorithm 1), an error model N_err on top of a recorded
    surrogate (``kind = combined``: N_sim + N_err, Algorithm 2; ``error`` is read as ``combined``) or on top of
    the analytical model (``kind = hybrid``, beyond the paper)."""

    kind: Literal["surrogate", "combined", "hybrid"]
    dataset_id: RecordId
    base_model_id: RecordId | None = Field(None, description="The surrogate under N_err (kind = error)")
    preset: Preset = "smoke"
    overrides: Overrides | None = Field(None, description="Training settings to override (validated)")
    seed: Seed = 0

    @model_validator(mode="before")
    @classmethod
    def _legacy_kind(cls, data: Any) -> Any:
        if isinstance(data, dict) and data.get("kind") == "error":  # the earlier name of the combined model
            data = {**data, "kind": "combined"}
        return data

    @model_validator(mode="after")
    def _base(self) -> ModelCreate:
        if self.kind == "combined" and self.base_model_id is None:
            raise ValueError("base_model_id: required for kind = combined")
        if self.kind != "combined" and self.base_model_id is not None:
            raise ValueError("base_model_id: only for kind = combined")
        return self


class ModelPublic(RecordPublic):
    kind: str
    dataset_id: int | None
    base_model_id: int | None
