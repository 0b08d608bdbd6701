"""Training data for the learned models: 50 Hz views, leak-free splits, rollout windows, stand-in runs.

- :func:`split_runs` splits by whole runs (or, with one run or ``mode="blocks"``, by disjoint time blocks), so no
  validation sample is a shifted copy of a training sample (the public implementation's leak).
- :class:`WindowSet` holds 50 Hz series and gathers batches of windows ``(x_0..x_n, u_0..u_{n-1})``; training series
  may be taken at several phases of the 1 kHz grid (each phase is another 50 Hz series of the same training run).
- :func:`standin_runs` rolls a batched one-step model (e.g. the paper's published surrogate) under random
  square-wave commands: 50 Hz runs for tests and for work before the physics engine's datasets exist.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

from core.data.format import Run
from core.state import DT_MODEL, P_MAX, P_MIN, clamp_pressure, default_x0


def _slice(run: Run, lo: int, hi: int, name: str) -> Run:
    xt = None if run.x_true is None else run.x_true[lo:hi]
    return Run(run.t[lo:hi], run.u[lo:hi], run.x[lo:hi], xt, name)


@dataclass
class Split:
    """Training and validation runs, and where each validation piece came from: (run index, start, stop)."""

    train: list[Run]
    val: list[Run]
    train_spans: list[tuple[int, int, int]]
    val_spans: list[tuple[int, int, int]]


def split_runs(
    runs: list[Run],
    val_fraction: float,
    *,
    mode: Literal["runs", "blocks"] = "runs",
    seed: int = 0,
    blocks_per_run: int = 5,
) -> Split:
    """Split ``runs`` into training and validation without overlap.

    ``mode="runs"`` (needs ≥ 2 runs, else falls back to blocks): a seeded choice of whole runs, about
    ``val_fraction`` of the samples, at least one run on each side. ``mode="blocks"``: each run is cut into
    ``blocks_per_run`` contiguous blocks and a seeded choice of ``round(val_fraction · blocks)`` blocks (at least
    one) goes to validation; windows are later drawn inside each piece, so none straddles the boundary.
    Spans are (run index, first sample, end sample) in the runs' own sample indices.
    """
    rng = np.random.default_rng(seed)
    if mode == "runs" and len(runs) >= 2:
        order = rng.permutation(len(runs))
        total = sum(len(r.t) for r in runs)
        val_idx: list[int] = []
        acc = 0
        for i in order[:-1]:
            if acc >= val_fraction * total and val_idx:
                break
            val_idx.append(int(i))
            acc += len(runs[i].t)
        tr_idx = [i for i in range(len(runs)) if i not in val_idx]
        return Split(
            [runs[i] for i in tr_idx],
            [runs[i] for i in sorted(val_idx)],
            [(i, 0, len(runs[i].t)) for i in tr_idx],
            [(i, 0, len(runs[i].t)) for i in sorted(val_idx)],
        )
    train: list[Run] = []
    val: list[Run] = []
    tr_sp: list[tuple[int, int, int]] = []
    va_sp: list[tuple[int, int, int]] = []
    for ri, run in enumerate(runs):
        n = len(run.t)
        k = max(2, min(blocks_per_run, n // 2))
        edges = np.linspace(0, n, k + 1).astype(int)
        n_val = min(k - 1, max(1, round(val_fraction * k)))
        val_blocks = set(rng.choice(k, size=n_val, replace=False).tolist())
        for b in range(k):
            lo, hi = int(edges[b]), int(edges[b + 1])
            piece = _slice(run, lo, hi, f"{run.name}[{lo}:{hi}]")
            if b in val_blocks:
                val.append(piece)
                va_sp.append((ri, lo, hi))
            else:
                train.append(piece)
                tr_sp.append((ri, lo, hi))
    return Split(train, val, tr_sp, va_sp)


def series_of(run: Run, source: Literal["measured", "true"]) -> np.ndarray:
    """The state series of a run (N, 8): measured, or the ground truth where the run has one."""
    if source == "true" and run.x_true is not None:
        return run.x_true
    return run.x


def model_rate_views(run: Run, phases: int, dt: float = DT_MODEL) -> list[Run]:
    """``phases`` 50 Hz views of a fine-grid run (offsets spread over the decimation factor); one if already 50 Hz."""
    k = max(1, round(dt / run.dt)) if run.dt > 0 else 1
    if k == 1:
        return [run]
    offsets = np.unique(np.linspace(0, k, phases, endpoint=False).astype(int))
    return [_slice(run, int(o), len(run.t), run.name).at_rate(dt) for o in offsets]


class WindowSet:
    """Concatenated 50 Hz series and the valid window starts for horizon ``n``.

    batch(idx, n) -> x: (B, n+1, 8), u: (B, n, 4) as float32 tensors (u_i is the command held over step i);
    past(idx, k) -> (B, k−1, 8): the k − 1 recorded states before each start, oldest first (state-history
    models). With ``starts(n, stride, history=k)`` every start has those k − 1 states inside its own series
    (one run, one split piece, one phase), so no history crosses a split boundary or a run's start.
    """

    def __init__(self, runs: list[Run], source: Literal["measured", "true"] = "measured") -> None:
        xs, us, starts, lens = [], [], [], []
        off = 0
        for r in runs:
            xs.append(series_of(r, source))
            us.append(r.u)
            starts.append(off)
            lens.append(len(r.t))
            off += len(r.t)
        self.x = torch.as_tensor(np.concatenate(xs) if xs else np.zeros((0, 8)), dtype=torch.float32)
        self.u = torch.as_tensor(np.concatenate(us) if us else np.zeros((0, 4)), dtype=torch.float32)
        self._starts = np.asarray(starts, dtype=np.int64)
        self._lens = np.asarray(lens, dtype=np.int64)

    def starts(self, n: int, stride: int = 1, history: int = 1) -> np.ndarray:
        """Global indices of every window start with n+1 states inside one series, every ``stride`` samples;
        with ``history`` = k, also the k − 1 states before the start lie inside the same series."""
        h = history - 1
        out = [
            s + np.arange(h, ln - n, stride)
            for s, ln in zip(self._starts, self._lens, strict=True)
            if ln > n + h
        ]
        return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)

    def batch(self, idx: np.ndarray, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        ii = torch.as_tensor(idx, dtype=torch.long)[:, None] + torch.arange(n + 1)
        return self.x[ii], self.u[ii[:, :n]]

    def past(self, idx: np.ndarray, history: int) -> torch.Tensor:
        """The k − 1 states before each start (B, k−1, 8), oldest first; the starts must come from
        ``starts(..., history=k)`` (checked: no slot may fall outside its start's series)."""
        idx = np.asarray(idx, dtype=np.int64)
        series = np.searchsorted(self._starts, idx, side="right") - 1
        if history > 1 and np.any(idx - (history - 1) < self._starts[series]):
            raise ValueError("history: a window's past states would cross the start of its series")
        ii = torch.as_tensor(idx, dtype=torch.long)[:, None] + torch.arange(1 - history, 0)
        return self.x[ii]


def standin_runs(
    model: Any,
    runs: int,
    duration_s: float,
    seed: int,
    *,
    hold_s: tuple[float, float] = (0.3, 2.0),
    noise: dict[str, float] | None = None,
    name: str = "standin",
) -> list[Run]:
    """50 Hz runs of a batched one-step ``model`` (``.step(x, u)``, dt 0.02 s) under random square waves.

    Commands: each chamber's level uniform in [P_MIN, P_MAX] kPa, held for a uniform random time in ``hold_s``.
    The runs start at :func:`core.state.default_x0` and are simulated side by side (batched over runs).
    ``noise`` (keys ``p`` kPa, ``dq`` rad/s, ``q`` rad: Gaussian std) adds sensor noise to ``x``; ``x_true``
    holds the noise-free state.
    """
    rng = np.random.default_rng(seed)
    n = round(duration_s / DT_MODEL)
    u = np.empty((runs, n, 4))
    for r in range(runs):
        for c in range(4):
            i = 0
            while i < n:
                hold = max(1, round(rng.uniform(*hold_s) / DT_MODEL))
                u[r, i : i + hold, c] = rng.uniform(P_MIN, P_MAX)
                i += hold
    u = clamp_pressure(u)
    x = torch.as_tensor(np.tile(default_x0(), (runs, 1)), dtype=torch.float32)
    ut = torch.as_tensor(u, dtype=torch.float32)
    xs = np.empty((runs, n, 8))
    for i in range(n):
        xs[:, i] = x.numpy()
        x = model.step(x, ut[:, i])
    meas = xs.copy()
    if noise:
        std = np.array([noise.get("p", 0.0)] * 4 + [noise.get("dq", 0.0)] * 2 + [noise.get("q", 0.0)] * 2)
        meas = meas + rng.normal(size=meas.shape) * std
    t = np.arange(n) * DT_MODEL
    return [Run(t.copy(), u[r], meas[r], xs[r], f"{name}_{r:03d}") for r in range(runs)]


def plant_runs(
    plant: str | dict[str, Any],
    runs: int,
    duration_s: float,
    seed: int,
    *,
    signal: dict[str, Any] | None = None,
    rig: dict[str, Any] | None = None,
) -> list[Run]:
    """Runs of a plant (1 kHz grid, measured + true state) from ``core.data.generate.generate_dataset``
    (imported lazily: the physics package), for training or evaluation."""
    from core.data.generate import generate_dataset

    return list(generate_dataset(plant, runs, duration_s, seed, signal=signal, rig=rig).runs)


@torch.no_grad()
def synthetic_windows(
    model: Any, cfg: Any, n: int, seed: int, *, batch: int = 8192
) -> tuple[torch.Tensor, torch.Tensor]:
    """Windows of a batched one-step ``model`` from off-trajectory start states (see
    :class:`core.learning.config.AugmentConfig` ``cfg``): x (P, n+1, 8), u (P, n, 4), float32."""
    gen = torch.Generator().manual_seed(int(seed))
    xs, us = [], []
    for lo in range(0, cfg.pool, batch):
        b = min(batch, cfg.pool - lo)
        p = P_MIN + (P_MAX - P_MIN) * torch.rand(b, 4, generator=gen)
        dq = cfg.velocity_std * torch.randn(b, 2, generator=gen)
        q = cfg.angle_max * (2 * torch.rand(b, 2, generator=gen) - 1)
        x = torch.cat([p, dq, q], -1)
        u = torch.empty(b, n, 4)
        cur = P_MIN + (P_MAX - P_MIN) * torch.rand(b, 4, generator=gen)
        for i in range(n):
            switch = torch.rand(b, 4, generator=gen) < cfg.switch_prob
            cur = torch.where(switch, P_MIN + (P_MAX - P_MIN) * torch.rand(b, 4, generator=gen), cur)
            u[:, i] = cur
        traj = [x]
        for i in range(n):
            x = model.step(x, u[:, i])
            traj.append(x)
        xs.append(torch.stack(traj, 1).float())
        us.append(u)
    return torch.cat(xs), torch.cat(us)
