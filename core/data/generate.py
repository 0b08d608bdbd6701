"""Dataset generation: N runs × duration at 1 kHz from the analytical model or the virtual rig.

Each run gets its own command signal (default: random square waves per chamber, see :mod:`core.signals`) with a
seed drawn from ``seed``; the rig's sensor samples (irregular, ≈400 Hz) are interpolated onto the uniform 1 ms
grid as the paper did; the true state is kept beside the measured one. Metadata records the plant and every
parameter, the signal spec, the seeds, units, rates and the code revision.
"""

from __future__ import annotations

import datetime as _dt
import time
from typing import Any

import numpy as np

from core.data.format import Dataset, Run
from core.progress import ProgressCallback, ProgressTracker
from core.signals import make_signal
from core.state import DT_SIM, INPUT_NAMES, STATE_NAMES, STATE_UNITS
from core.version import code_revision

#: The default command signal per plant kind. The rig's follows the hardware data behind the paper's error
#: network (pressures ≈30–360 kPa, holds of up to 4 s).
DEFAULT_SIGNALS: dict[str, dict[str, Any]] = {
    "analytical": {"kind": "square"},
    "rig": {"kind": "square", "low": 30.0, "high": 360.0, "hold_min": 0.5, "hold_max": 4.0},
}


def run_seeds(seed: int, runs: int) -> list[int]:
    """Independent per-run seeds derived from ``seed`` (recorded in the metadata)."""
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(runs)]


def plant_spec(plant: str | dict[str, Any] | Any, rig: dict[str, Any] | None = None) -> Any:
    """The typed plant spec (:mod:`core.plants.registry`) of a dataset: ``plant`` a kind, a spec dict or a spec,
    ``rig`` RigConfig overrides (a rig only). Only plants that simulate batched runs (``simulate_runs``: the
    analytical model and the rig) make datasets here; a robot's runs are collected (``core.hardware.collect``)."""
    from pydantic import BaseModel

    from core.plants.registry import validate_plant_spec

    if isinstance(plant, str):
        spec: dict[str, Any] = {"plant": plant}
    elif isinstance(plant, BaseModel):
        spec = plant.model_dump()
    else:
        spec = dict(plant)
    if rig:
        if spec.get("plant") != "rig":
            raise ValueError("rig: options given for a non-rig plant")
        spec = {**spec, **rig}
    typed = validate_plant_spec(spec)
    if not callable(getattr(typed, "simulate_runs", None)):
        raise ValueError(f"plant: datasets are simulated on 'analytical' or 'rig', not {spec.get('plant')!r}")
    return typed


def generate_dataset(
    plant: str | dict[str, Any],
    runs: int,
    duration_s: float,
    seed: int,
    *,
    signal: dict[str, Any] | None = None,
    rig: dict[str, Any] | None = None,
    progress: ProgressCallback | None = None,
) -> Dataset:
    """``runs`` runs of ``duration_s`` s on a uniform 1 ms grid (duration_s·1000 + 1 samples each).

    plant: "analytical" | "rig" or a plant spec ``{"plant": ..., ...}`` (see :func:`core.plants.factory.make_plant`);
    rig: RigConfig overrides for the rig. Returns a :class:`Dataset` with x (measured) and x_true per run.
    """
    if runs < 1:
        raise ValueError("runs: must be >= 1")
    if not duration_s > 0:
        raise ValueError("duration_s: must be > 0")
    spec = plant_spec(plant, rig)
    dt = DT_SIM
    n_steps = round(duration_s / dt)
    t = dt * np.arange(n_steps + 1)
    seeds = run_seeds(seed, runs)
    sig_spec = signal if signal is not None else DEFAULT_SIGNALS[spec.plant]
    signals = [make_signal(sig_spec, duration_s, s) for s in seeds]
    u = np.stack([sg(t) for sg in signals])  # (R, N + 1, 4): the command in effect at each grid time
    t0 = time.perf_counter()
    tracker = ProgressTracker(1.0, progress)
    sim = spec.simulate_runs(u, dt, seeds, progress=progress)
    run_list = [Run(t, u[i], sim.x_meas[i], sim.x_true[i], f"run_{i:03d}") for i in range(runs)]
    tracker.update(1.0, "simulated")
    plant_meta, extra = sim.plant, dict(sim.extra)
    meta = dataset_metadata(
        plant_meta, signals[0].spec, seed, seeds, duration_s, time.perf_counter() - t0, **extra
    )
    return Dataset(run_list, meta)


def dataset_metadata(
    plant_meta: Any,
    signal_spec: Any,
    seed: int,
    seeds: list[int],
    duration_s: float,
    generation_s: float,
    **extra: Any,
) -> dict[str, Any]:
    """A generated dataset's metadata (one definition for local and fanned-out generation): the plant and signal
    specs, seeds, duration (s), the 1 ms grid and the 50 Hz training view, names and units, code revision,
    creation time, generation time (s) and any ``extra`` entries (integrator, sensor statistics, fan-out)."""
    return {
        "plant": plant_meta,
        "signal": signal_spec,
        "seed": int(seed),
        "run_seeds": list(seeds),
        "runs_count": len(seeds),
        "duration_s": float(duration_s),
        "dt": DT_SIM,
        "rates": {"grid_hz": 1 / DT_SIM, "training_view_dt": 0.02},
        "state_names": list(STATE_NAMES),
        "state_units": list(STATE_UNITS),
        "input_names": list(INPUT_NAMES),
        "code_revision": code_revision(),
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "generation_s": round(generation_s, 3),
        **extra,
    }
