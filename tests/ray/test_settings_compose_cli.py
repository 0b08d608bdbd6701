"""Executor settings, the compose profile of the cluster mode and the bench command's input checks."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError
from typer.testing import CliRunner

from app.cli.main import cli
from app.settings import Settings

ROOT = Path(__file__).resolve().parents[2]


def test_executor_defaults_to_local_and_reads_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SOFTMPC_EXECUTOR", raising=False)
    monkeypatch.delenv("SOFTMPC_RAY_ADDRESS", raising=False)
    assert Settings().executor == "local" and Settings().ray_address is None
    monkeypatch.setenv("SOFTMPC_EXECUTOR", "ray")
    monkeypatch.setenv("SOFTMPC_RAY_ADDRESS", "ray-head:6379")
    s = Settings()
    assert (s.executor, s.ray_address) == ("ray", "ray-head:6379")
    monkeypatch.setenv("SOFTMPC_EXECUTOR", "dask")
    with pytest.raises(ValidationError, match="executor"):
        Settings()


def test_compose_ray_profile_has_a_head_a_worker_and_a_service_on_ray() -> None:
    yaml = pytest.importorskip("yaml")
    services = yaml.safe_load((ROOT / "docker-compose.yml").read_text())["services"]
    ray_services = {k: v for k, v in services.items() if "ray" in v.get("profiles", [])}
    assert set(ray_services) == {"ray-head", "ray-worker", "softmpc-ray"}
    assert "--head" in ray_services["ray-head"]["command"]
    assert "--address=ray-head:6379" in ray_services["ray-worker"]["command"]
    env = ray_services["softmpc-ray"]["environment"]
    assert env["SOFTMPC_EXECUTOR"] == "ray" and env["SOFTMPC_RAY_ADDRESS"]
    assert ray_services["ray-head"]["build"]["args"]["LOCK"] == "requirements/lock-ray.txt"
    assert "profiles" not in services["softmpc"]  # the default service stays local


def test_bench_ray_rejects_a_bad_plant_with_exit_2() -> None:
    result = CliRunner().invoke(cli, ["bench", "ray", "--plant", "moon"])
    assert result.exit_code == 2, result.output
    assert "--plant" in result.output and len(result.output.strip().splitlines()) == 1
