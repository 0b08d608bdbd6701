"""Tracking metrics (nempc.md), defined once and used everywhere: CLI, reproduce, service, dashboard.

Definitions, with q_ref,k and q_k the reference and actual angles (u, v) at the k-th control step:
- tracking error e_k = ‖q_ref,k − q_k‖₂ over (u, v) (rad); ``mean_error``, ``median_error``, ``std_error``
  (population std, ddof 0), ``p95_error``, ``max_error``, ``rms_error``;
- per axis: ``mean_error_u``/``_v`` and ``median_error_u``/``_v`` of |q_ref − q| per axis (rad);
- ITAE: for each reference segment (step) s starting at t_s and ending at the next start (or at the end of the
  run), Σ_k (t_k − t_s)·e_k·Δt_k over that segment's samples (left rectangle rule, Δt_k = t_{k+1} − t_k, the last
  sample's Δt the median step); summed over the segments (rad·s²). ``itae_u``/``itae_v`` use |per-axis error|;
- controller step time (wall time of one ``controller.step``): ``step_time_ms_median``, ``step_time_ms_p99``,
  ``step_time_ms_max``; ``deadline_misses``: steps whose compute time exceeded the control period.
"""

from __future__ import annotations

import numpy as np


def _itae(t: np.ndarray, err: np.ndarray, segments: np.ndarray) -> float:
    if len(t) == 0:
        return 0.0
    dt = np.diff(t)
    last = float(np.median(dt)) if len(dt) else 0.0
    dt = np.append(dt, last)
    starts = np.sort(np.asarray(segments, dtype=float))
    # the segment of each sample: the last start ≤ t (samples before the first start belong to it)
    idx = np.clip(np.searchsorted(starts, t + 1e-9, side="right") - 1, 0, len(starts) - 1)
    return float(np.sum((t - starts[idx]).clip(min=0.0) * err * dt))


def compute_metrics(
    t: np.ndarray,
    ref: np.ndarray,
    q: np.ndarray,
    *,
    segments: np.ndarray | None = None,
    step_time_s: np.ndarray | None = None,
    control_dt: float | None = None,
) -> dict[str, float]:
    """The metrics above for one run.

    t: (N,) s; ref, q: (N, 2) rad; segments: (S,) start times of the reference's steps (default: one, at t[0]);
    step_time_s: (N,) controller compute times; control_dt: the control period (s) for deadline misses.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    ref = np.asarray(ref, dtype=float).reshape(-1, 2)
    q = np.asarray(q, dtype=float).reshape(-1, 2)
    if not (len(t) == len(ref) == len(q)):
        raise ValueError(f"compute_metrics: lengths t {len(t)}, ref {len(ref)}, q {len(q)}")
    segs = np.array([t[0] if len(t) else 0.0]) if segments is None else np.asarray(segments, dtype=float)
    d = ref - q
    e = np.linalg.norm(d, axis=1)
    out: dict[str, float] = {"n_steps": float(len(t)), "duration_s": float(t[-1] - t[0]) if len(t) else 0.0}
    if len(t):
        out.update(
            mean_error=float(e.mean()),
            median_error=float(np.median(e)),
            std_error=float(e.std()),
            p95_error=float(np.percentile(e, 95)),
            max_error=float(e.max()),
            rms_error=float(np.sqrt(np.mean(e * e))),
            mean_error_u=float(np.abs(d[:, 0]).mean()),
            mean_error_v=float(np.abs(d[:, 1]).mean()),
            median_error_u=float(np.median(np.abs(d[:, 0]))),
            median_error_v=float(np.median(np.abs(d[:, 1]))),
            itae=_itae(t, e, segs),
            itae_u=_itae(t, np.abs(d[:, 0]), segs),
            itae_v=_itae(t, np.abs(d[:, 1]), segs),
        )
    if step_time_s is not None and len(step_time_s):
        st = np.asarray(step_time_s, dtype=float) * 1e3
        out.update(
            step_time_ms_median=float(np.median(st)),
            step_time_ms_p99=float(np.percentile(st, 99)),
            step_time_ms_max=float(st.max()),
        )
        if control_dt is not None:
            out["deadline_misses"] = float(np.sum(st > control_dt * 1e3))
    return out
