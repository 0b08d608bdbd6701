"""Fast batched simulation of long runs of the analytical model (dataset generation).

A batched torch RK4 step costs ≈1–2 ms of per-operation overhead whatever the batch size, so 250 k sequential
steps would take minutes. The model is strongly damped (poles ≈ −17, −20, −242 s⁻¹), so a long run is cut into
segments of ``segment_s`` that are simulated side by side; each starts ``warmup_s`` before its segment, from the
static equilibrium of the command in effect there, under the same command signal, and the warm-up is discarded.
After a warm-up of 1 s the initial error has decayed by ≈ e^(−17) ≈ 4e-8; the first segment starts exactly at x0.
``bench sim`` and tests/physics measure the agreement with the continuous run.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from core.physics.model import JointKernel, static_equilibrium
from core.physics.params import JointParams
from core.progress import ProgressCallback, ProgressTracker
from core.state import DT_SIM, clamp_pressure

SEGMENT_S = 2.0
#: Measured here (tests/physics, /tmp bench): one RK4 step over 1500 rows costs ≈1.7 ms CPU with the numpy
#: kernel, ≈3.2 ms with torch on one thread and ≈19 ms with torch on two (its threads spin on small ops under
#: load); so the default backend is numpy. ``backend="torch"`` keeps the torch path (other dtypes).
WARMUP_S = 1.0


def simulate_continuous(
    params: JointParams,
    x0: np.ndarray,
    u: np.ndarray,
    dt: float = DT_SIM,
    *,
    backend: str = "numpy",
    dtype: torch.dtype = torch.float64,
) -> np.ndarray:
    """Plain sequential RK4 over the whole run: x0 (R, 8), u (R, N, 4) kPa → states (R, N + 1, 8).

    backend "numpy" (float64; fastest for a few runs) or "torch" (``dtype``; the same kernel as the fast path).
    """
    ker = JointKernel(params)
    uc = clamp_pressure(np.asarray(u, dtype=np.float64))
    if backend == "numpy":
        x = np.asarray(x0, dtype=np.float64).copy()
        out_np = np.empty((uc.shape[0], uc.shape[1] + 1, 8))
        out_np[:, 0] = x
        for n in range(uc.shape[1]):
            x = ker.rk4_step(x, uc[:, n], dt)
            out_np[:, n + 1] = x
        return out_np
    ut = torch.as_tensor(uc, dtype=dtype)
    xt = torch.as_tensor(np.asarray(x0, dtype=np.float64), dtype=dtype)
    out = torch.empty((ut.shape[0], ut.shape[1] + 1, 8), dtype=dtype)
    out[:, 0] = xt
    for n in range(ut.shape[1]):
        xt = ker.rk4_step(xt, ut[:, n], dt)
        out[:, n + 1] = xt
    return out.numpy()


def simulate_segmented(
    params: JointParams,
    x0: np.ndarray,
    u: np.ndarray,
    dt: float = DT_SIM,
    *,
    segment_s: float = SEGMENT_S,
    warmup_s: float = WARMUP_S,
    backend: str = "numpy",
    dtype: torch.dtype = torch.float64,
    progress: ProgressCallback | None = None,
) -> np.ndarray:
    """Segmented RK4 (see the module docstring): x0 (R, 8), u (R, N, 4) kPa → states (R, N + 1, 8)."""
    u = clamp_pressure(np.asarray(u, dtype=np.float64))
    x0 = np.asarray(x0, dtype=np.float64).reshape(-1, 8)
    n_runs, n_steps, _ = u.shape
    seg = max(1, round(segment_s / dt))
    n_seg = int(np.ceil(n_steps / seg))
    warm = 0 if n_seg == 1 else max(0, round(warmup_s / dt))
    ker = JointKernel(params)
    starts = np.arange(n_seg) * seg  # first state index of each segment
    run_idx = np.repeat(np.arange(n_runs), n_seg)
    seg_start = np.tile(starts, n_runs)
    # initial guesses at the warm-up start: pressures at the command, at rest, in static equilibrium
    n_w = np.clip(seg_start - warm, 0, n_steps - 1)
    u_w = u[run_idx, n_w]
    guess = np.concatenate([u_w, np.zeros((len(run_idx), 2)), static_equilibrium(u_w, params)], -1)
    # rows whose warm-up would begin before t = 0 wait at x0 until t = 0 (the first segment has no warm-up)
    early = seg_start - warm < 0
    guess[early] = x0[run_idx[early]]
    total = warm + seg
    tracker = ProgressTracker(total, progress)
    if backend not in ("numpy", "torch"):
        raise ValueError(f"backend: {backend!r} is not 'numpy' or 'torch'")
    xp: Any = np if backend == "numpy" else torch
    ua: Any
    x: Any
    x_start: Any
    rows: Any
    base: Any
    out: Any
    if xp is np:
        ua, x, x_start = u, guess, x0[run_idx]
        rows, base = run_idx, seg_start - warm
        out = np.empty((len(run_idx), seg, 8))
    else:
        ua = torch.as_tensor(u, dtype=dtype)
        x = torch.as_tensor(guess, dtype=dtype)
        x_start = torch.as_tensor(x0[run_idx], dtype=dtype)
        rows, base = torch.as_tensor(run_idx), torch.as_tensor(seg_start - warm)
        out = torch.empty((len(run_idx), seg, 8), dtype=dtype)
    for k in range(total):
        n = (base + k).clip(0, n_steps - 1)
        x = ker.rk4_step(x, ua[rows, n], dt)
        if k < warm:
            wait = base + k + 1 <= 0  # still before t = 0: hold the initial state
            if bool(wait.any()):
                x = xp.where(wait[:, None], x_start, x)
        else:
            out[:, k - warm] = x
        if progress is not None and (k % 200 == 0 or k == total - 1):
            tracker.update(k + 1, "simulating", step=k + 1)
    if xp is torch:
        out = out.numpy()
    states = out.reshape(n_runs, n_seg * seg, 8)[:, :n_steps]
    return np.concatenate([x0[:, None, :], states], 1)
