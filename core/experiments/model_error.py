"""The model's error in closed loop: what the applied plan predicted against what was measured (issue #17).

Row k's plan predicts the angles at t_k + i·dt_model (i = 0..T; ``plan[k, i]``); with r = dt_model / control_dt
control rows per model step, its prediction for i = j lands on row k + j·r. Two errors per row n, both the norm
of the (u, v) difference in rad against the measured angles of row n:

- ``model_error_1``: one step ahead, ``plan[n − r, 1]`` against row n;
- ``model_error_h``: at the horizon's end, ``plan[n − T·r, T]`` against row n (the plan's last prediction).

NaN where the row is too early for its prediction. The live monitor averages them over the last second.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from core.state import ANGLES


def model_errors(plan: np.ndarray, x_meas: np.ndarray, every: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """(one-step (N,), horizon-end (N,)) errors in rad of plans (N, T+1, 2) against measured states (N, 8); ``every``
    = r control rows per model step (None: 1)."""
    r = max(1, int(every or 1))
    n, t1 = plan.shape[0], plan.shape[1]
    q = x_meas[:, ANGLES]
    one = np.full(n, np.nan)
    end = np.full(n, np.nan)
    if t1 > 1 and n > r:
        one[r:] = np.linalg.norm(plan[: n - r, 1] - q[r:], axis=1)
    h = (t1 - 1) * r
    if t1 > 1 and n > h:
        end[h:] = np.linalg.norm(plan[: n - h, t1 - 1] - q[h:], axis=1)
    return one, end


def latest_model_errors(plans: list[np.ndarray], x_meas: list[np.ndarray], every: int) -> dict[str, float]:
    """The two errors (rad) of the newest row of a running log (plans (T+1, 2), states (8,)); only those defined."""
    out: dict[str, float] = {}
    n, r = len(plans), max(1, int(every))
    if n == 0:
        return out
    q = np.asarray(x_meas[-1])[ANGLES]
    t1 = len(plans[-1])
    if t1 > 1 and n > r:
        out["model_error_1"] = float(np.linalg.norm(plans[n - 1 - r][1] - q))
    h = (t1 - 1) * r
    if t1 > 1 and n > h:
        out["model_error_h"] = float(np.linalg.norm(plans[n - 1 - h][t1 - 1] - q))
    return out
