"""Settings: one typed object from SOFTMPC_ environment variables."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from app.settings import Settings


def test_environment_prefix_is_read(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("SOFTMPC_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("SOFTMPC_PORT", "8123")
    monkeypatch.setenv("SOFTMPC_WORKERS", "3")
    s = Settings()
    assert s.resolved_data_dir == tmp_path.resolve()
    assert s.port == 8123 and s.workers == 3
    assert s.db_url == f"sqlite:///{tmp_path.resolve() / 'softmpc.db'}"


def test_explicit_values_override_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SOFTMPC_PORT", "8123")
    assert Settings(port=9000).port == 9000


def test_a_public_bind_needs_a_token(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SOFTMPC_API_TOKEN", raising=False)
    with pytest.raises(ValidationError, match="SOFTMPC_API_TOKEN"):
        Settings(host="0.0.0.0")
    assert Settings(host="0.0.0.0", api_token="s3cret-0123456789").api_token == "s3cret-0123456789"


@pytest.mark.parametrize(("field", "value"), [("port", 70000), ("workers", 0), ("device", "tpu")])
def test_bad_values_are_refused_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ValidationError, match=field):
        Settings(**{field: value})
