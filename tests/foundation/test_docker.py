"""Static checks of the Docker deployment (no Docker engine runs here): hadolint plus the properties we promise."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCKERFILE = (ROOT / "Dockerfile").read_text()


def _instructions() -> list[tuple[str, str]]:
    text = re.sub(r"\\\n", " ", DOCKERFILE)
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            op, _, rest = line.partition(" ")
            out.append((op.upper(), rest.strip()))
    return out


def test_hadolint_is_clean() -> None:
    exe = shutil.which("hadolint") or str(Path(sys.executable).parent / "hadolint")
    proc = subprocess.run([exe, str(ROOT / "Dockerfile")], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_multi_stage_with_a_torch_build_argument() -> None:
    ins = _instructions()
    assert sum(op == "FROM" for op, _ in ins) >= 2
    args = {rest.split("=")[0] for op, rest in ins if op == "ARG"}
    assert {"TORCH_INDEX", "TORCH_VERSION"} <= args
    assert any(op == "RUN" and "${TORCH_INDEX}" in rest for op, rest in ins)


def test_runs_as_a_non_root_user() -> None:
    users = [rest for op, rest in _instructions() if op == "USER"]
    assert users, "no USER instruction"
    assert users[-1].split(":")[0] not in ("root", "0")


def test_healthcheck_probes_healthz() -> None:
    checks = [rest for op, rest in _instructions() if op == "HEALTHCHECK"]
    assert len(checks) == 1 and "/healthz" in checks[0]


def test_volume_for_data_and_exec_form_cmd() -> None:
    ins = _instructions()
    volumes = [rest for op, rest in ins if op == "VOLUME"]
    assert volumes and "/data" in volumes[-1]
    env = " ".join(rest for op, rest in ins if op == "ENV")
    assert "SOFTMPC_DATA_DIR=/data" in env
    cmd = [rest for op, rest in ins if op == "CMD"][-1]
    assert json.loads(cmd)[0] == "softmpc"


@pytest.mark.parametrize("path", ["web", "migrations", "alembic.ini"])
def test_image_carries_the_runtime_files(path: str) -> None:
    copies = " ".join(rest for op, rest in _instructions() if op == "COPY")
    assert path in copies
    assert (ROOT / path).exists()


def test_compose_has_volumes_and_a_gpu_profile() -> None:
    compose = (ROOT / "docker-compose.yml").read_text()
    assert "softmpc-data:/data" in compose
    assert re.search(r"profiles:\s*\[\"gpu\"\]", compose)
    assert "capabilities: [gpu]" in compose
    assert "SOFTMPC_API_TOKEN" in compose
