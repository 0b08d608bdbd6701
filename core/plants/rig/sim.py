"""The rig's batched simulator: runs side by side (numpy, RK4 at ``dt_sim``), sequential state kept per run.

Rig state per run (15): p1..p4 (kPa), u̇, v̇, u, v (the true joint state, the first 8), z_u, z_v (Bouc–Wen),
τ_maxwell (2 branches × 2 axes), p_supply (kPa gauge). Commands are clamped to 8–400 kPa, then delayed by
``delay_ms`` (tubing and command latency) before the embedded pressure loop sees them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.plants.rig.config import RigConfig, RigParams, resolve
from core.plants.rig.mechanics import MechanicsLayer
from core.plants.rig.scalar import ScalarRig
from core.plants.rig.sensing import Sensor
from core.plants.rig.valves import ValveLayer
from core.progress import ProgressCallback, ProgressTracker
from core.resample import interpolate
from core.state import clamp_pressure, default_x0

N_RIG = 15


class RigSim:
    """``n`` copies of one rig instance (sensor noise seeded per run by ``seeds``).

    ``scalar``: step on Python floats (:class:`~core.plants.rig.scalar.ScalarRig`, the same formulas ≈8× faster
    for one run); default: for a single run (``n == 1``), the batched numpy layers otherwise.
    """

    def __init__(self, rp: RigParams, seeds: list[int], *, scalar: bool | None = None) -> None:
        self.rp = rp
        self.n = len(seeds)
        self.dt = float(rp.config.dt_sim)
        self.mech = MechanicsLayer(rp)
        self.valves = ValveLayer(rp)
        self.delay = int(rp["delay_ms"] * 1e-3 / self.dt + 0.5)
        self.seeds = [int(s) for s in seeds]
        self.scalar = (
            ScalarRig(self.mech, self.valves) if (self.n == 1 if scalar is None else scalar) else None
        )
        if self.scalar is not None and self.n != 1:
            raise ValueError("scalar: the float path steps one run (n = 1)")
        self.reset(None)

    def reset(self, x0: np.ndarray | None) -> None:
        x0 = (
            np.tile(default_x0(), (self.n, 1))
            if x0 is None
            else np.asarray(x0, dtype=np.float64).reshape(self.n, 8)
        )
        self.x = np.zeros((self.n, N_RIG))
        self.x[:, :8] = x0
        self.x[:, 14] = self.valves.ps0
        self.buf = np.repeat(clamp_pressure(x0[:, None, :4]), self.delay, axis=1)
        self.t = 0.0
        self.sensors = [Sensor(self.rp, np.random.default_rng(s)) for s in self.seeds]

    def derivative(self, x: np.ndarray, u: np.ndarray, t: float) -> np.ndarray:
        p, qd, q = x[:, 0:4], x[:, 4:6], x[:, 6:8]
        z, tm, ps = x[:, 8:10], x[:, 10:14].reshape(-1, 2, 2), x[:, 14]
        dp, dps = self.valves.derivative(p, ps, u, q, qd, t)
        qdd, dz, dtm = self.mech.derivative(p, qd, q, z, tm, t)
        return np.concatenate([dp, qdd, qd, dz, dtm.reshape(-1, 4), dps[:, None]], -1)

    def advance(self, u: np.ndarray) -> np.ndarray:
        """Apply commands u (n, k, 4) kPa for k steps; returns true states (n, k + 1, 8), the current one first."""
        u = clamp_pressure(np.asarray(u, dtype=np.float64))
        k = u.shape[1]
        u_all = np.concatenate([self.buf, u], 1) if self.delay else u
        out = np.empty((self.n, k + 1, 8))
        out[:, 0] = self.x[:, :8]
        if self.scalar is not None:
            self._advance_scalar(u_all, k, out)
        else:
            self._advance_batched(u_all, k, out)
        if self.delay:
            self.buf = u_all[:, -self.delay :]
        return out

    def _advance_scalar(self, u_all: np.ndarray, k: int, out: np.ndarray) -> None:
        assert self.scalar is not None
        rk4, dt = self.scalar.rk4, self.dt
        xs = self.x[0].tolist()
        us = u_all[0, :k].tolist()
        t = self.t
        rows = []
        for j in range(k):
            uj = us[j]
            xs = rk4(xs, (uj[0], uj[1], uj[2], uj[3]), t, dt)
            t = t + dt
            rows.append(xs)
        self.t = t
        if rows:
            arr = np.asarray(rows)
            out[0, 1:] = arr[:, :8]
            self.x = arr[-1:].copy()

    def _advance_batched(self, u_all: np.ndarray, k: int, out: np.ndarray) -> None:
        x, dt = self.x, self.dt
        f = self.derivative
        for j in range(k):
            uj = u_all[:, j]
            t = self.t
            k1 = f(x, uj, t)
            k2 = f(x + (0.5 * dt) * k1, uj, t)
            k3 = f(x + (0.5 * dt) * k2, uj, t)
            k4 = f(x + dt * k3, uj, t)
            x = x + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
            self.t = t + dt
            out[:, j + 1] = x[:, :8]
        self.x = x


@dataclass
class RigRuns:
    """Batched rig runs on the uniform grid: measured (resampled) and true states (R, N + 1, 8)."""

    t: np.ndarray
    x_meas: np.ndarray
    x_true: np.ndarray
    samples: list[tuple[np.ndarray, np.ndarray]]
    describe: dict[str, Any]
    sensor_stats: dict[str, Any] = field(default_factory=dict)


def simulate_rig_runs(
    config: RigConfig,
    u: np.ndarray,
    dt: float,
    seeds: list[int],
    *,
    x0: np.ndarray | None = None,
    progress: ProgressCallback | None = None,
    chunk_s: float = 1.0,
) -> RigRuns:
    """Run the rig under commands u (R, N + 1, 4) on a grid of step ``dt`` (= config.dt_sim).

    The command u[:, n] is in effect on [t_n, t_{n+1}). Sensor samples are interpolated onto the grid.
    """
    rp = resolve(config)
    if abs(dt - rp.config.dt_sim) > 1e-12:
        raise ValueError(f"dt: the rig dataset grid must equal dt_sim ({rp.config.dt_sim})")
    sim = RigSim(rp, seeds)
    sim.reset(x0)
    n_runs, n_pts, _ = u.shape
    n_steps = n_pts - 1
    t = dt * np.arange(n_pts)
    x_true = np.empty((n_runs, n_pts, 8))
    x_true[:, 0] = sim.x[:, :8]
    chunk = max(1, round(chunk_s / dt))
    per_run: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in range(n_runs)]
    tracker = ProgressTracker(n_steps, progress)
    for i, s in enumerate(sim.sensors):
        per_run[i].append(s.sample(t[:1], x_true[i, :1]))
    done = 0
    while done < n_steps:
        k = min(chunk, n_steps - done)
        seg = sim.advance(u[:, done : done + k])
        x_true[:, done + 1 : done + k + 1] = seg[:, 1:]
        tg = t[done : done + k + 1]
        for i, s in enumerate(sim.sensors):
            per_run[i].append(s.sample(tg, seg[i]))  # the sensor never repeats a sample time
        done += k
        tracker.update(done, "simulating rig", step=done)
    samples = [(np.concatenate([a for a, _ in pr]), np.concatenate([b for _, b in pr])) for pr in per_run]
    x_meas = np.stack([interpolate(ts, xs, t) for ts, xs in samples])
    intervals = np.concatenate([np.diff(ts) for ts, _ in samples])
    stats = {
        "samples": int(sum(len(ts) for ts, _ in samples)),
        "mean_rate_hz": float(1.0 / intervals.mean()) if len(intervals) else 0.0,
        "interval_std_ms": float(intervals.std() * 1e3) if len(intervals) else 0.0,
        "resampled_to_dt": dt,
    }
    return RigRuns(t, x_meas, x_true, samples, rp.describe(), stats)
