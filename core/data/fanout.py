"""Dataset generation split into chunks of runs, for fanning out over workers (Ray tasks, processes, hosts).

Engine-free: :func:`generate_fanout` takes a ``map_chunks`` callable that runs :func:`generate_chunk` over a list
of :class:`ChunkSpec` and returns the results in order (``serial_map`` runs them here; ``app.jobs.ray_executor``
runs them as Ray tasks). Each run keeps the seed :func:`core.data.generate.run_seeds` gives it in the whole
dataset, its signal is drawn from that seed alone, and runs are simulated independently (batched within a
chunk), so the merged dataset equals :func:`core.data.generate.generate_dataset` for the same ``seed`` within
float tolerance, whatever the chunking. Metadata records the chunking (``fanout``) beside the usual fields.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.data.format import Dataset, Run
from core.data.generate import DEFAULT_SIGNALS, dataset_metadata, plant_spec, run_seeds
from core.progress import ProgressCallback, ProgressTracker
from core.signals import make_signal
from core.state import DT_SIM


@dataclass(frozen=True)
class ChunkSpec:
    """Runs ``first .. first + len(seeds) - 1`` of a dataset: their seeds, the plant spec and the signal spec."""

    spec: dict[str, Any]
    duration_s: float
    seeds: tuple[int, ...]
    first: int
    signal: dict[str, Any]


@dataclass
class ChunkResult:
    """The runs of one chunk (arrays: t (N+1,), u (N+1, 4) kPa, x / x_true (N+1, 8)) and its plant facts."""

    first: int
    runs: list[Run]
    plant_meta: dict[str, Any]
    signal_spec: dict[str, Any]
    extra: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0


MapChunks = Callable[[Callable[[ChunkSpec], ChunkResult], list[ChunkSpec]], list[ChunkResult]]


def split_runs(runs: int, chunks: int) -> list[range]:
    """``runs`` indices in ``min(chunks, runs)`` contiguous, nearly equal ranges."""
    if runs < 1:
        raise ValueError("runs: must be >= 1")
    if chunks < 1:
        raise ValueError("chunks: must be >= 1")
    n = min(chunks, runs)
    edges = np.linspace(0, runs, n + 1).round().astype(int)
    return [range(int(a), int(b)) for a, b in itertools.pairwise(edges)]


def plan_chunks(
    plant: str | dict[str, Any],
    runs: int,
    duration_s: float,
    seed: int,
    chunks: int,
    *,
    signal: dict[str, Any] | None = None,
    rig: dict[str, Any] | None = None,
) -> list[ChunkSpec]:
    """The chunk specs of a dataset of ``runs`` runs split ``chunks`` ways (validates like generate_dataset)."""
    if not duration_s > 0:
        raise ValueError("duration_s: must be > 0")
    spec = plant_spec(plant, rig).model_dump(mode="json")
    seeds = run_seeds(seed, runs)
    sig = signal if signal is not None else DEFAULT_SIGNALS[spec["plant"]]
    return [
        ChunkSpec(spec, float(duration_s), tuple(seeds[r.start : r.stop]), r.start, dict(sig))
        for r in split_runs(runs, chunks)
    ]


def generate_chunk(chunk: ChunkSpec) -> ChunkResult:
    """Simulate the runs of one chunk, exactly as :func:`core.data.generate.generate_dataset` does them."""
    t0 = time.perf_counter()
    spec, n = chunk.spec, len(chunk.seeds)
    dt = DT_SIM
    n_steps = round(chunk.duration_s / dt)
    t = dt * np.arange(n_steps + 1)
    signals = [make_signal(chunk.signal, chunk.duration_s, s) for s in chunk.seeds]
    u = np.stack([sg(t) for sg in signals])
    names = [f"run_{chunk.first + i:03d}" for i in range(n)]
    sim = plant_spec(spec).simulate_runs(u, dt, list(chunk.seeds))
    runs = [Run(t, u[i], sim.x_meas[i], sim.x_true[i], names[i]) for i in range(n)]
    plant_meta, extra = sim.plant, dict(sim.extra)
    return ChunkResult(chunk.first, runs, plant_meta, signals[0].spec, extra, time.perf_counter() - t0)


def serial_map(fn: Callable[[ChunkSpec], ChunkResult], chunks: list[ChunkSpec]) -> list[ChunkResult]:
    """Run the chunks one after another in this process (the reference for any other ``map_chunks``)."""
    return [fn(c) for c in chunks]


def _merge_sensor(stats: Sequence[dict[str, Any]]) -> dict[str, Any]:
    samples = sum(int(s.get("samples", 0)) for s in stats)
    if not samples:
        return dict(stats[0]) if stats else {}
    rate = sum(float(s.get("mean_rate_hz", 0.0)) * int(s.get("samples", 0)) for s in stats) / samples
    return {**stats[0], "samples": samples, "mean_rate_hz": rate, "interval_std_ms": None}


def merge_chunks(
    results: Sequence[ChunkResult], *, seed: int, duration_s: float, generation_s: float, engine: str
) -> Dataset:
    """One :class:`Dataset` from the chunk results (ordered by run index), metadata as generate_dataset's."""
    ordered = sorted(results, key=lambda r: r.first)
    runs = [run for r in ordered for run in r.runs]
    first = ordered[0]
    extra = dict(first.extra)
    if "sensor" in extra:
        extra["sensor"] = _merge_sensor([r.extra.get("sensor", {}) for r in ordered])
    fanout = {
        "engine": engine,
        "chunks": [[r.first, len(r.runs)] for r in ordered],
        "chunk_s": [round(r.seconds, 3) for r in ordered],
    }
    meta = dataset_metadata(
        first.plant_meta,
        first.signal_spec,
        seed,
        run_seeds(seed, len(runs)),
        duration_s,
        generation_s,
        fanout=fanout,
        **extra,
    )
    return Dataset(runs, meta)


def generate_fanout(
    plant: str | dict[str, Any],
    runs: int,
    duration_s: float,
    seed: int,
    *,
    chunks: int,
    map_chunks: MapChunks = serial_map,
    engine: str = "serial",
    signal: dict[str, Any] | None = None,
    rig: dict[str, Any] | None = None,
    progress: ProgressCallback | None = None,
) -> Dataset:
    """Like :func:`core.data.generate.generate_dataset`, with the runs split into ``chunks`` work items."""
    plan = plan_chunks(plant, runs, duration_s, seed, chunks, signal=signal, rig=rig)
    tracker = ProgressTracker(1.0, progress)
    tracker.update(0.0, f"{len(plan)} chunk(s) of {runs} run(s) on {engine}")
    t0 = time.perf_counter()
    results = map_chunks(generate_chunk, plan)
    if len(results) != len(plan):
        raise RuntimeError(f"fan-out returned {len(results)} of {len(plan)} chunks")
    ds = merge_chunks(
        results, seed=seed, duration_s=duration_s, generation_s=time.perf_counter() - t0, engine=engine
    )
    tracker.update(1.0, "merged")
    return ds
