"""One typed Settings object, read from the environment (prefix ``SOFTMPC_``); CLI flags override it."""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

#: The repository root (web/ and migrations/ live here).
ROOT = Path(os.environ.get("SOFTMPC_ROOT") or Path(__file__).resolve().parent.parent)
LOOPBACK = {"127.0.0.1", "localhost", "::1"}
#: Bind addresses that mean "every interface" (any Host name may then reach the service).
WILDCARD = {"0.0.0.0", "::", ""}
#: Shortest API token accepted when binding beyond loopback (where the token is the only defence).
MIN_TOKEN_LENGTH = 16


class Settings(BaseSettings):
    """Service configuration. Every field maps to ``SOFTMPC_<NAME>``."""

    model_config = SettingsConfigDict(env_prefix="SOFTMPC_", extra="ignore")

    data_dir: Path = Field(Path("var"), description="Database, artifacts and job logs live here")
    database_url: str | None = Field(
        None, description="SQLAlchemy URL; default sqlite:///<data_dir>/softmpc.db"
    )
    host: str = Field("127.0.0.1", description="Bind address of the REST API and dashboard")
    port: int = Field(8000, ge=0, le=65535, description="Port of the REST API and dashboard")
    viser_port: int = Field(
        8080, ge=0, le=65535, description="Port of the viser live view (0: any free port)"
    )
    api_token: str | None = Field(
        None,
        max_length=4096,
        description=f"Bearer token; required when binding beyond loopback (under {MIN_TOKEN_LENGTH} characters: a warning)",
    )
    allowed_hosts: str = Field(
        "",
        max_length=4096,
        description="Comma-separated extra Host names the service answers to (besides the bind address and "
        "loopback; a wildcard bind answers any Host unless this is set): a request for any other Host gets 421",
    )
    device: Literal["cpu", "cuda", "auto"] = Field("auto", description="Tensor device for jobs")
    workers: int = Field(
        default_factory=lambda: os.cpu_count() or 1, ge=1, le=64, description="Concurrent jobs"
    )
    live: bool = Field(True, description="Start the viser live view with the service")
    foxglove_port: int | None = Field(
        None,
        ge=0,
        le=65535,
        description="Also serve the live view as a Foxglove WebSocket stream on this port (0: any free port; "
        "unset: off; needs live). No authentication: see docs/live-view.md",
    )
    foxglove_host: str = Field(
        "127.0.0.1", max_length=255, description="Bind address of the Foxglove WebSocket stream"
    )
    migrate_on_start: bool = Field(True, description="Upgrade the database schema to head at start")
    heartbeat_s: float = Field(2.0, gt=0, le=60, description="Worker heartbeat period (s)")
    lease_s: float = Field(15.0, gt=0, le=600, description="A job whose heartbeat is older than this is lost")
    max_event_streams: int = Field(
        32, ge=1, le=1000, description="Server-sent event streams open at once (429 beyond)"
    )
    jobs_paused: bool = Field(False, description="Queue jobs but start none (maintenance, API fuzzing)")
    executor: Literal["local", "ray"] = Field(
        "local",
        description="Where jobs fan out: 'local' (supervised processes only) or 'ray' (the job's supervised "
        "process stays its owner and submits its fan-out work as Ray tasks; see docs/ray.md)",
    )
    ray_address: str | None = Field(
        None,
        description="With executor=ray: an existing Ray cluster's address (host:port of its GCS, or 'auto'); "
        "unset: the service starts a local Ray",
    )
    paper_dir: Path = Field(
        ROOT.parent / "shared" / "data" / "dlmpc",
        description='The paper\'s published networks (a model or learned plant {"kind": "paper"} loads them)',
    )
    ray_num_cpus: int | None = Field(
        None, ge=1, le=1024, description="CPUs of the local Ray the service starts (unset: all cores)"
    )

    @model_validator(mode="after")
    def _require_token_beyond_loopback(self) -> Settings:
        if self.host not in LOOPBACK and not self.api_token:
            raise ValueError(
                f"SOFTMPC_API_TOKEN is required when binding to {self.host!r} (anything but loopback)"
            )
        if self.foxglove_port is not None and not self.live:
            raise ValueError(
                "SOFTMPC_FOXGLOVE_PORT: the Foxglove stream is fed by the live view (SOFTMPC_LIVE=1)"
            )
        return self

    @property
    def warnings(self) -> list[str]:
        """What the settings allow but should not (logged at start-up and listed by ``/readyz``): a token shorter
        than :data:`MIN_TOKEN_LENGTH` characters on a bind beyond loopback. It is served (a lab's short test
        token keeps working, and wrong tokens are rate limited per client), not refused."""
        out = []
        if self.host not in LOOPBACK and self.api_token and len(self.api_token) < MIN_TOKEN_LENGTH:
            out.append(
                f"SOFTMPC_API_TOKEN is {len(self.api_token)} characters, under {MIN_TOKEN_LENGTH}, while binding "
                f"to {self.host!r}: anyone who reaches the port can guess it; use a long random token (python -c "
                "'import secrets; print(secrets.token_urlsafe(24))')"
            )
        return out

    @property
    def host_names(self) -> set[str] | None:
        """Host names (lower case, no port) a request may name; None: any (a wildcard bind, no allowed_hosts)."""
        extra = {h.strip().lower() for h in self.allowed_hosts.split(",") if h.strip()}
        if self.host in WILDCARD and not extra:
            return None
        names = LOOPBACK | extra
        if self.host not in WILDCARD:
            names.add(self.host.lower())
        return names

    @property
    def resolved_data_dir(self) -> Path:
        return self.data_dir.expanduser().resolve()

    @property
    def db_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{self.resolved_data_dir / 'softmpc.db'}"

    @property
    def artifacts_dir(self) -> Path:
        return self.resolved_data_dir / "artifacts"

    @property
    def torch_device(self) -> str:
        if self.device != "auto":
            return self.device
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"


@lru_cache
def get_settings() -> Settings:
    return Settings()
