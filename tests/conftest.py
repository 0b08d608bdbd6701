"""Shared fixtures. Each area keeps its own fixtures in tests/<area>/conftest.py."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
DLMPC_DIR = SHARED / "data" / "dlmpc"
ARTIFACTS = ROOT / "test-artifacts"


@pytest.fixture(scope="session", autouse=True)
def _private_data_dir(tmp_path_factory: pytest.TempPathFactory) -> None:
    """CLI commands record into SOFTMPC_DATA_DIR (default ./var): tests never touch the developer's ./var."""
    os.environ.setdefault("SOFTMPC_DATA_DIR", str(tmp_path_factory.mktemp("softmpc-var")))


@pytest.fixture(scope="session")
def dlmpc_dir() -> Path:
    """The paper's published networks (../shared/data/dlmpc); skipped where shared/ is absent, outside CI."""
    if not (DLMPC_DIR / "model_simulated.pth").is_file():
        if os.environ.get("CI"):
            pytest.fail(f"{DLMPC_DIR} missing in CI")
        pytest.skip("../shared/data/dlmpc not available")
    return DLMPC_DIR


@pytest.fixture(scope="session")
def artifacts_dir() -> Path:
    """Where tests leave screenshots and figures for people to look at."""
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS
