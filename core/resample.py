"""The paper's interpolation of irregular sensor samples onto a uniform grid (1 ms by default)."""

from __future__ import annotations

import numpy as np


def uniform_grid(t_end: float, dt: float = 1e-3, t0: float = 0.0) -> np.ndarray:
    """Times t0, t0 + dt, …, up to t_end inclusive (within dt/2): (N,) s."""
    n = int(np.floor((t_end - t0) / dt + 0.5)) + 1
    return t0 + dt * np.arange(max(n, 1))


def interpolate(t_samples: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``values`` (N, d) sampled at increasing ``t_samples`` (N,) onto ``grid`` (M,).

    Outside the sampled span the first / last sample is held. Returns (M, d).
    """
    t_samples = np.asarray(t_samples, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2 or len(values) != len(t_samples) or len(t_samples) == 0:
        raise ValueError(f"interpolate: shapes t {t_samples.shape}, values {values.shape}")
    if np.any(np.diff(t_samples) <= 0):
        raise ValueError("interpolate: sample times must increase strictly")
    idx = np.clip(np.searchsorted(t_samples, grid, side="right") - 1, 0, len(t_samples) - 1)
    nxt = np.minimum(idx + 1, len(t_samples) - 1)
    span = t_samples[nxt] - t_samples[idx]
    w = np.where(span > 0, (grid - t_samples[idx]) / np.where(span > 0, span, 1.0), 0.0)
    w = np.clip(w, 0.0, 1.0)[:, None]
    return values[idx] * (1 - w) + values[nxt] * w


def hold(t_events: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Zero-order hold: the last event at or before each grid time (the first before it). (M, d)."""
    idx = np.clip(np.searchsorted(np.asarray(t_events), grid, side="right") - 1, 0, len(t_events) - 1)
    return np.asarray(values)[idx]
