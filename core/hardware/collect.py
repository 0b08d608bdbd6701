"""Hardware data collection: the paper's bounded random square-wave commands (section 2.4) sent to a robot,
its states recorded with the robot's own timestamps and interpolated onto the uniform 1 ms grid (as the paper
did with its hardware data), as a :class:`core.data.format.Dataset` usable for error-model training exactly
like rig data (``x_true`` is absent: a robot has no ground truth).

Signals and per-run seeds come from :mod:`core.signals` and :func:`core.data.generate.run_seeds`; the default
signal is the rig's (:data:`core.data.generate.DEFAULT_SIGNALS` ``["rig"]``). A safety stop ends collection
early: the runs recorded so far, including the interrupted one, are kept and the stop is in the metadata.
"""

from __future__ import annotations

import datetime as _dt
import time
from typing import Any

import numpy as np

from core.data.format import Dataset, Run
from core.data.generate import DEFAULT_SIGNALS, run_seeds
from core.hardware.plant import HardwarePlant
from core.hardware.safety import SafetyStop
from core.plants.base import Sample
from core.progress import ProgressCallback, ProgressTracker
from core.resample import hold, interpolate, uniform_grid
from core.signals import make_signal
from core.state import DT_SIM, INPUT_NAMES, STATE_NAMES, STATE_UNITS
from core.version import code_revision

#: Longest single hold sent to the robot (s): progress and stop checks happen at least this often.
MAX_HOLD_S = 0.1


def samples_to_run(samples: list[Sample], duration_s: float, name: str, dt: float = DT_SIM) -> Run:
    """Irregular robot samples → a :class:`Run` on the uniform ``dt`` grid over [0, min(duration, last t)].

    States are interpolated linearly; the command in effect is held (zero-order) from each sample's ``u``.
    """
    if len(samples) < 2:
        raise ValueError(f"run {name}: {len(samples)} samples; need at least 2")
    t = np.array([s.t for s in samples])
    keep = np.concatenate([[True], np.diff(t) > 0])  # robot timestamps increase; drop exact repeats
    t = t[keep]
    x = np.stack([s.x for s in samples])[keep]
    u = np.stack([s.u for s in samples])[keep]
    grid = uniform_grid(min(duration_s, float(t[-1]) - float(t[0])), dt, float(t[0]))
    return Run(grid - grid[0], hold(t, u, grid), interpolate(t, x, grid), None, name)


def _segments(signal: Any, duration_s: float) -> list[tuple[float, np.ndarray]]:
    """(start time, command) wherever the command changes on the 1 ms grid, holds split at MAX_HOLD_S."""
    grid = uniform_grid(duration_s, DT_SIM)
    u = signal(grid)
    change = np.concatenate([[True], np.any(np.diff(u, axis=0) != 0, axis=1)])
    starts = list(grid[change])
    out: list[tuple[float, np.ndarray]] = []
    for i, t0 in enumerate(starts):
        t1 = starts[i + 1] if i + 1 < len(starts) else duration_s
        k = int(np.searchsorted(grid, t0))
        for ts in np.arange(t0, t1 - 1e-9, MAX_HOLD_S):
            out.append((float(ts), u[k]))
    return out


def collect_dataset(
    plant: HardwarePlant,
    runs: int,
    duration_s: float,
    seed: int,
    *,
    signal: dict[str, Any] | None = None,
    settle_s: float = 0.5,
    progress: ProgressCallback | None = None,
) -> Dataset:
    """``runs`` runs of ``duration_s`` s of square-wave commands on ``plant``, resampled to 1 ms.

    Before each run the robot holds its first command for ``settle_s``. Returns the dataset; on a safety stop the
    runs so far (the interrupted one too, when it has samples) and ``metadata["safety_stop"]``.
    """
    if runs < 1:
        raise ValueError("runs: must be >= 1")
    if not duration_s > 0:
        raise ValueError("duration_s: must be > 0")
    seeds = run_seeds(seed, runs)
    sig_spec = signal if signal is not None else DEFAULT_SIGNALS["rig"]
    signals = [make_signal(sig_spec, duration_s, s) for s in seeds]
    tracker = ProgressTracker(runs * duration_s, progress)
    run_list: list[Run] = []
    stop: dict[str, Any] | None = None
    t_start = time.perf_counter()
    for i, sg in enumerate(signals):
        segs = _segments(sg, duration_s)
        samples: list[Sample] = []
        name = f"run_{i:03d}"
        t_run0 = 0.0
        try:
            plant.reset(seed=seeds[i])
            plant.step(segs[0][1], settle_s)  # settle on the first level, not recorded
            plant.drain_samples()
            t_run0 = plant.t
            first = plant.measure()
            samples.append(Sample(0.0, first.x, first.u))
            for k, (ts, u) in enumerate(segs):
                t_next = segs[k + 1][0] if k + 1 < len(segs) else duration_s
                plant.step(u, t_next - ts)
                samples += [Sample(s.t - t_run0, s.x, s.u) for s in plant.drain_samples()]
                tracker.update(i * duration_s + t_next, f"{name}: {t_next:.1f} / {duration_s:g} s")
            # the states up to the end of the last hold (the robot's clock may lag the wall clock a little)
            plant.wait_for_time(t_run0 + duration_s, timeout=max(2.0, 5 * plant.config.safety.watchdog_s))
            samples += [Sample(s.t - t_run0, s.x, s.u) for s in plant.drain_samples()]
        except SafetyStop as exc:
            samples += [Sample(s.t - t_run0, s.x, s.u) for s in plant.drain_samples()] if samples else []
            stop = {**exc.event.to_dict(), "run": name}
        samples = [s for s in samples if s.t >= 0]
        if len(samples) >= 2:
            run_list.append(samples_to_run(samples, duration_s, name))
        if stop is not None:
            break
    meta: dict[str, Any] = {
        "plant": plant.describe(),
        "signal": signals[0].spec,
        "seed": int(seed),
        "run_seeds": seeds,
        "runs_count": len(run_list),
        "duration_s": float(duration_s),
        "dt": DT_SIM,
        "rates": {"grid_hz": 1 / DT_SIM, "training_view_dt": 0.02, "robot_hz": plant.config.rate_hz},
        "state_names": list(STATE_NAMES),
        "state_units": list(STATE_UNITS),
        "input_names": list(INPUT_NAMES),
        "code_revision": code_revision(),
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "generation_s": round(time.perf_counter() - t_start, 3),
        "link": plant.stats(),
        "safety_events": [e.to_dict() for e in plant.events],
        "resampling": "states linear, command zero-order hold, robot timestamps",
    }
    if stop is not None:
        meta["safety_stop"] = stop
    return Dataset(run_list, meta)
