"""The live model-error monitor (app/live/monitor.py): last-second means of the runner's model errors, swaps
marked, a new run starts over; and the runner's frames and columns carry the errors it shows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.live.monitor import ModelMonitor
from core.experiments.model_error import latest_model_errors, model_errors


def _frame(t: float, e1: float | None, eh: float | None, version: int) -> dict:
    m: dict = {"model_version": version}
    if e1 is not None:
        m["model_error_1"] = e1
    if eh is not None:
        m["model_error_h"] = eh
    return {"t": t, "metrics": m}


def test_the_monitor_averages_the_last_second_and_marks_swaps() -> None:
    mon = ModelMonitor()
    assert mon.text() == "No model errors yet."
    for k in range(100):  # 2 s at 50 Hz; the first 0.1 s have no horizon-end error yet
        t = 0.02 * k
        mon.on_frame(_frame(t, 0.01 if t < 0.9 else 0.03, None if k < 5 else 0.1, 0 if t < 1.5 else 1))
    e = mon.last_second()
    assert e["one_step"] == pytest.approx(0.03) and e["horizon_end"] == pytest.approx(0.1)
    assert mon.swaps == [(pytest.approx(1.5), 1)]
    assert "v1" in mon.text() and "swapped to v1 at t = 1.50 s" in mon.text()
    mon.on_frame(_frame(0.0, 0.5, None, 0))  # a new run: time went back
    assert mon.swaps == [] and mon.last_second()["one_step"] == 0.5
    assert math.isnan(mon.last_second()["horizon_end"])


def test_model_errors_compare_each_plan_with_the_measured_angles_it_predicted() -> None:
    n, horizon, r = 12, 3, 2  # 2 control rows per model step
    q = np.stack([np.arange(n) * 0.1, -np.arange(n) * 0.1], 1)
    x = np.zeros((n, 8))
    x[:, 6:8] = q
    plan = np.zeros((n, horizon + 1, 2))
    for k in range(n):  # a perfect prediction plus 0.01 rad on u at the horizon's end
        for i in range(horizon + 1):
            j = min(k + i * r, n - 1)
            plan[k, i] = q[j] + ([0.01, 0.0] if i == horizon else 0.0)
    one, end = model_errors(plan, x, r)
    assert np.isnan(one[:r]).all() and np.allclose(one[r:], 0.0)
    assert np.isnan(end[: horizon * r]).all() and np.allclose(end[horizon * r :], 0.01)
    latest = latest_model_errors(list(plan), list(x), r)
    assert latest["model_error_1"] == pytest.approx(0.0) and latest["model_error_h"] == pytest.approx(0.01)
    assert latest_model_errors(list(plan[:1]), list(x[:1]), r) == {}
