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
from core.progress import ProgressCallback, ProgressTracker, sub_callback
from core.signals import make_signal
from core.state import DT_SIM, INPUT_NAMES, STATE_NAMES, STATE_UNITS, default_x0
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


def _plant_spec(plant: str | dict[str, Any], rig: dict[str, Any] | None) -> dict[str, Any]:
    spec: dict[str, Any] = {"plant": plant} if isinstance(plant, str) else dict(plant)
    kind = spec.get("plant")
    if kind not in ("analytical", "rig"):
        raise ValueError(f"plant: datasets come from 'analytical' or 'rig', not {kind!r}")
    if rig:
        if kind != "rig":
            raise ValueError("rig: options given for a non-rig plant")
        spec = {**spec, **rig}
    return spec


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
    spec = _plant_spec(plant, rig)
    kind = spec["plant"]
    dt = DT_SIM
    n_steps = round(duration_s / dt)
    t = dt * np.arange(n_steps + 1)
    seeds = run_seeds(seed, runs)
    sig_spec = signal if signal is not None else DEFAULT_SIGNALS[kind]
    signals = [make_signal(sig_spec, duration_s, s) for s in seeds]
    u = np.stack([sg(t) for sg in signals])  # (R, N + 1, 4): the command in effect at each grid time
    t0 = time.perf_counter()
    extra: dict[str, Any] = {}
    if kind == "analytical":
        from core.physics.params import JointParams
        from core.physics.simulate import SEGMENT_S, WARMUP_S, simulate_segmented

        params = JointParams(**spec.get("params", {}))
        x0 = np.tile(default_x0(), (runs, 1))
        states = simulate_segmented(params, x0, u[:, :-1], dt, progress=progress)
        run_list = [Run(t, u[i], states[i], states[i], f"run_{i:03d}") for i in range(runs)]
        plant_meta: dict[str, Any] = {"kind": "analytical", "params": params.model_dump(), "dt_sim": dt}
        extra["integrator"] = {"method": "rk4", "segment_s": SEGMENT_S, "warmup_s": WARMUP_S}
    else:
        from core.plants.rig import RigConfig, simulate_rig_runs

        cfg = RigConfig(**{k: v for k, v in spec.items() if k != "plant"})
        tracker = ProgressTracker(1.0, progress)
        sim = simulate_rig_runs(cfg, u, dt, seeds, progress=sub_callback(progress, 0.0, 0.98))
        run_list = [Run(t, u[i], sim.x_meas[i], sim.x_true[i], f"run_{i:03d}") for i in range(runs)]
        tracker.update(1.0, "resampled")
        plant_meta = sim.describe
        extra["sensor"] = sim.sensor_stats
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
