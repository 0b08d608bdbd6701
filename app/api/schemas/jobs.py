"""Bodies and answers of /jobs (the diagnostic sleep job)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field, StrictInt, model_validator

from app.api.schemas.common import Status, Strict, UTCDateTime


class SleepJobCreate(Strict):
    """The diagnostic job kind: sleeps in steps, reports progress, writes metric points; no science."""

    kind: Literal["sleep"] = "sleep"
    seconds: float = Field(1.0, gt=0, le=600)
    steps: StrictInt = Field(10, ge=1, le=10_000)
    metrics_per_step: StrictInt = Field(1, ge=0, le=1000)
    fail_at_step: StrictInt | None = Field(None, ge=0, le=10_000)

    @model_validator(mode="after")
    def _points(self) -> SleepJobCreate:
        if self.steps * self.metrics_per_step > MAX_SLEEP_POINTS:
            raise ValueError(f"metrics_per_step: steps × metrics_per_step must be at most {MAX_SLEEP_POINTS}")
        return self


#: The most metric points one sleep job may write.
MAX_SLEEP_POINTS = 100_000


class JobPublic(BaseModel):
    id: int
    kind: str
    status: Status
    params: dict[str, Any]
    record_type: str | None
    record_id: int | None
    attempt: int
    pid: int | None
    heartbeat_at: UTCDateTime | None
    progress: float
    message: str
    eta_s: float | None
    error: str | None
    exit_code: int | None
    cancel_requested: bool
    created_at: UTCDateTime
    started_at: UTCDateTime | None
    finished_at: UTCDateTime | None
    links: dict[str, str] = Field(default_factory=dict)
