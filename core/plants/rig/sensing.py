"""L5 sensing and timing: what the rig's sensors report.

Samples arrive at ≈``sample_hz`` with uniform ±``jitter_ms`` jitter, rare drops and rare late samples. At each
sample the true state is interpolated between simulation steps; angles come from two orientation trackers
(base and tip), each with ``sensor_noise_deg`` of rotation noise per axis, turned into (u, v) by the inverse
kinematics; velocities are the difference quotient of successive measured angles through a causal first-order
low-pass (``velocity_cutoff_hz``); pressures carry noise and are quantised. With the layer off the sensors
report the true state at every simulation step.
"""

from __future__ import annotations

import math

import numpy as np

from core.physics.kinematics import exp_so3, inverse, rotation
from core.plants.rig.config import RigParams


class Sensor:
    """One run's sensors; sequential state (next sample time, last angles, velocity filter) carries over chunks."""

    def __init__(self, rp: RigParams, rng: np.random.Generator) -> None:
        self.on = rp.config.l5_sensing
        self.rng = rng
        self.interval = 1.0 / float(rp["sample_hz"])
        self.jitter = float(rp["jitter_ms"]) * 1e-3
        self.drop = float(rp["drop_prob"])
        self.late = float(rp["late_prob"])
        self.late_s = float(rp["late_ms"]) * 1e-3
        self.noise = math.radians(float(rp["sensor_noise_deg"]))
        self.p_noise = float(rp["pressure_noise_kpa"])
        self.quantum = float(rp["pressure_quantum_kpa"])
        self.wc = 2 * math.pi * float(rp["velocity_cutoff_hz"])
        self.next_t = 0.0
        self.last_t: float | None = None
        self.last_q = np.zeros(2)
        self.vel = np.zeros(2)

    def _draw_times(self, t_end: float) -> np.ndarray:
        times = []
        t = self.next_t
        while t <= t_end + 1e-12:
            times.append(t)
            gap = self.interval + self.rng.uniform(-self.jitter, self.jitter)
            if self.rng.uniform() < self.late:
                gap += self.late_s
            while self.rng.uniform() < self.drop:
                gap += self.interval
            t += max(gap, 0.25 * self.interval)
        self.next_t = t
        return np.array(times)

    def sample(self, t_grid: np.ndarray, x_grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Samples with times in [t_grid[0], t_grid[-1]] from true states x_grid (n, 8) on t_grid (n,).

        Returns (times (k,), measured states (k, 8)).
        """
        if not self.on:
            sel = t_grid >= self.next_t - 1e-12
            if sel.any():
                self.next_t = float(t_grid[sel][-1]) + 0.5 * (
                    t_grid[1] - t_grid[0] if len(t_grid) > 1 else 1e-3
                )
            return t_grid[sel], x_grid[sel].copy()
        ts = self._draw_times(float(t_grid[-1]))
        if len(ts) == 0:
            return ts, np.zeros((0, 8))
        xs = np.stack([np.interp(ts, t_grid, x_grid[:, i]) for i in range(8)], -1)
        k = len(ts)
        n_b = self.rng.normal(0.0, self.noise, (k, 3))
        n_t = self.rng.normal(0.0, self.noise, (k, 3))
        r_rel = np.swapaxes(exp_so3(n_b), -1, -2) @ rotation(xs[:, 6:8]) @ exp_so3(n_t)
        q_meas = inverse(r_rel)
        p_meas = xs[:, 0:4] + self.rng.normal(0.0, self.p_noise, (k, 4))
        if self.quantum > 0:
            p_meas = np.round(p_meas / self.quantum) * self.quantum
        vel = np.empty((k, 2))
        v = self.vel
        last_t, last_q = self.last_t, self.last_q
        for i in range(k):
            if last_t is not None:
                dt = ts[i] - last_t
                raw = (q_meas[i] - last_q) / dt
                a = 1.0 - math.exp(-self.wc * dt)
                v = v + a * (raw - v)
            last_t, last_q = float(ts[i]), q_meas[i]
            vel[i] = v
        self.vel, self.last_t, self.last_q = v, last_t, last_q
        return ts, np.concatenate([p_meas, vel, q_meas], -1)
