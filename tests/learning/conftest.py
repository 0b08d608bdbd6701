"""Fixtures of the learning tests: stand-in runs rolled out from the paper's published networks.

The published surrogate plays the analytical model and surrogate + error network plays the rig (with sensor
noise on the measured state), so these tests need no physics engine.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import torch

from core.data.format import Run
from core.learning.data import standin_runs
from core.learning.dlmpc import DlmpcModel, load_dlmpc

RIG_NOISE = {"p": 1.0, "dq": 0.3, "q": 0.005}


@pytest.fixture(scope="session")
def paper_sim(dlmpc_dir: Path) -> DlmpcModel:
    return load_dlmpc(dlmpc_dir, with_error=False)


@pytest.fixture(scope="session")
def paper_rig(dlmpc_dir: Path) -> DlmpcModel:
    return load_dlmpc(dlmpc_dir, with_error=True)


@contextmanager
def one_thread() -> Iterator[None]:
    """Small nets run fastest on one thread (and a contended machine punishes more); restored afterwards."""
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(prev)


@pytest.fixture(scope="session")
def sim_runs(paper_sim: DlmpcModel) -> list[Run]:
    """Four 12 s runs of the stand-in analytical model at 50 Hz."""
    with one_thread():
        return standin_runs(paper_sim, 4, 12.0, seed=11, name="sim")


@pytest.fixture(scope="session")
def rig_runs(paper_rig: DlmpcModel) -> list[Run]:
    """Four 12 s runs of the stand-in rig at 50 Hz (noisy measured state, true state kept)."""
    with one_thread():
        return standin_runs(paper_rig, 4, 12.0, seed=12, noise=RIG_NOISE, name="rig")


@pytest.fixture(autouse=True)
def _one_thread_per_test() -> Iterator[None]:
    with one_thread():
        yield
