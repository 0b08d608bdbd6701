"""Fan-out dataset generation: equal to the local generate_dataset for the same seeds, locally and on Ray."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.jobs.ray_executor import ray_map
from core.data.fanout import generate_fanout, split_runs
from core.data.format import Dataset
from core.data.generate import generate_dataset


@given(st.integers(1, 200), st.integers(1, 64))
@settings(max_examples=60, deadline=None)
def test_split_runs_covers_every_run_once_in_nearly_equal_ranges(runs: int, chunks: int) -> None:
    parts = split_runs(runs, chunks)
    assert len(parts) == min(runs, chunks)
    assert [i for r in parts for i in r] == list(range(runs))
    sizes = [len(r) for r in parts]
    assert min(sizes) >= 1 and max(sizes) - min(sizes) <= 1


def assert_same_runs(a: Dataset, b: Dataset) -> None:
    assert [r.name for r in a.runs] == [r.name for r in b.runs]
    assert a.metadata["run_seeds"] == b.metadata["run_seeds"]
    for ra, rb in zip(a.runs, b.runs, strict=True):
        np.testing.assert_array_equal(ra.t, rb.t)
        np.testing.assert_array_equal(ra.u, rb.u)
        np.testing.assert_allclose(ra.x, rb.x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ra.x_true, rb.x_true, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("plant", ["analytical", "rig"])
def test_ray_fanout_of_12_runs_equals_local_generation(plant: str, ray_address: str) -> None:
    local = generate_dataset(plant, 12, 0.5, 11)
    fanned = generate_fanout(
        plant, 12, 0.5, 11, chunks=4, map_chunks=lambda fn, items: ray_map(fn, items), engine="ray"
    )
    assert_same_runs(local, fanned)
    assert fanned.metadata["fanout"]["chunks"] == [[0, 3], [3, 3], [6, 3], [9, 3]]
    assert fanned.metadata["plant"] == local.metadata["plant"]
    # different seeds give different data (the comparison above can fail)
    other = generate_fanout(plant, 12, 0.5, 12, chunks=3)
    assert not np.allclose(other.runs[0].x_true, local.runs[0].x_true)
