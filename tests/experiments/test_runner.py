"""The closed-loop runner: logging, what the controller sees, the real-time mode, on_frame, metrics."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from core.control import NEMPC, NEMPCConfig
from core.experiments.metrics import compute_metrics
from core.experiments.references import SineReference, StepReference
from core.experiments.runner import run_closed_loop
from tests.experiments.conftest import RelaxModel, RelaxPlant

REF = StepReference([[0.3, -0.2], [-0.2, 0.4]], hold_s=1.0)


class Recorder:
    """A controller that records what it sees and commands a fixed input (after an optional sleep)."""

    def __init__(self, u: tuple[float, ...] = (200, 100, 150, 150), sleep_s: float = 0.0) -> None:
        self.u = np.array(u, dtype=float)
        self.seen: list[np.ndarray] = []
        self.goals: list[np.ndarray] = []
        self.sleep_s = sleep_s

    def reset(self, x0: np.ndarray | None = None) -> None:
        self.seen = []

    def step(self, x_meas: np.ndarray, x_goal: np.ndarray) -> np.ndarray:
        self.seen.append(np.array(x_meas))
        self.goals.append(np.array(x_goal))
        if self.sleep_s:
            time.sleep(self.sleep_s)
        return self.u


def test_nempc_tracks_steps_and_the_log_is_complete(tmp_path: Path) -> None:
    ctrl = NEMPC(RelaxModel(), NEMPCConfig(population=128, control_dt=0.01, seed=0))
    res = run_closed_loop(RelaxPlant(), ctrl, REF, control_dt=0.01)
    n = 200
    assert res.t.shape == (n,) and res.x_meas.shape == (n, 8) and res.x_true is not None
    assert res.u.shape == (n, 4) and res.plan.shape == (n, 6, 2) and res.step_time_s.shape == (n,)
    assert np.allclose(np.diff(res.t), 0.01)
    assert res.metrics["median_error"] < 0.02
    again = compute_metrics(
        res.t, res.ref, res.q, segments=REF.segments(), step_time_s=res.step_time_s, control_dt=0.01
    )
    assert again == res.metrics  # the one metrics function
    path = res.write_csv(tmp_path / "ts.csv")
    header = path.read_text().splitlines()[0].split(",")
    for col in (
        "t",
        "ref_u",
        "ref_v",
        "u",
        "v",
        "u_meas",
        "v_meas",
        "p_ref1",
        "p_ref4",
        "true_u",
        "step_time_ms",
    ):
        assert col in header
    assert len(path.read_text().splitlines()) == n + 1
    assert res.meta["plant"]["kind"] == "test-relax" and res.meta["controller"]["population"] == 128


def test_controller_sees_only_the_sensors_and_metrics_use_the_truth() -> None:
    plant = RelaxPlant(offset=(0.1, -0.05))
    rec = Recorder()
    res = run_closed_loop(plant, rec, REF, control_dt=0.02)
    assert res.x_true is not None
    seen = np.array(rec.seen)
    assert np.allclose(seen, res.x_meas)
    assert np.allclose(seen[:, 6:] - res.x_true[:, 6:], [0.1, -0.05])
    assert np.allclose(res.q, res.x_true[:, 6:])


def test_zero_order_hold_at_the_control_rate() -> None:
    plant = RelaxPlant()
    run_closed_loop(plant, Recorder(), REF, control_dt=0.02)
    assert len(plant.calls) == 100 and all(d == pytest.approx(0.02) for _, d in plant.calls)


def test_realtime_applies_the_command_after_the_compute_time_and_counts_misses() -> None:
    ref = StepReference(
        [[0.1, 0.1]], hold_s=0.5
    )  # ≥ 5 steps of 15 ms even when a loaded machine stretches them
    plant = RelaxPlant()
    slow = Recorder(u=(300, 20, 200, 200), sleep_s=0.015)
    res = run_closed_loop(plant, slow, ref, control_dt=0.01, mode="realtime")
    # every step misses its 10 ms deadline: the previous command holds for the compute time (rounded up to the
    # plant's 1 ms), the new one for the rest of the control period it ends in, so the next measurement comes
    # 2 (or, on a busy machine, more) periods later, as the recorded compute time says, and never sooner
    assert res.metrics["deadline_misses"] == len(res.t) >= 5
    delay = np.ceil(res.step_time_s / 1e-3 - 1e-9) * 1e-3
    periods = np.maximum(1, np.ceil(delay / 0.01 - 1e-9))
    assert np.allclose(np.diff(res.t), periods[:-1] * 0.01)
    assert np.all(periods >= 2)
    first_hold, d0 = plant.calls[0]
    assert np.allclose(first_hold, [8, 8, 8, 8]) and d0 >= 0.015
    assert np.allclose(plant.calls[1][0], [300, 20, 200, 200])
    assert plant.calls[0][1] + plant.calls[1][1] == pytest.approx(periods[0] * 0.01)
    # the timing columns: latency = the delay the command took effect after, its state the row's own
    assert np.allclose(res.latency_s, delay) and np.array_equal(res.state_seq, np.arange(len(res.t)))
    assert res.metrics["ticks_skipped"] == np.sum(periods - 1)
    assert res.metrics["control_ticks"] == len(res.t) + res.metrics["ticks_skipped"]


def test_simulated_mode_ignores_the_compute_time() -> None:
    plant = RelaxPlant()
    res = run_closed_loop(plant, Recorder(sleep_s=0.012), StepReference([[0, 0]], 0.1), control_dt=0.01)
    assert len(res.t) == 10 and res.metrics["deadline_misses"] == 10
    assert all(d == pytest.approx(0.01) for _, d in plant.calls)


def test_on_frame_never_blocks_the_loop_and_its_failures_do_not_stop_it() -> None:
    release = threading.Event()
    frames: list[dict[str, Any]] = []

    def stuck(frame: dict[str, Any]) -> None:
        frames.append(frame)
        release.wait(30)  # blocks until the run is over

    res = run_closed_loop(RelaxPlant(), Recorder(), REF, control_dt=0.02, on_frame=stuck)
    release.set()
    assert len(res.t) == 100
    assert res.meta["frames_dropped"] > 0
    f = frames[0]
    assert set(f) == {"t", "x_meas", "x_true", "ref", "u", "plan", "metrics"}
    assert len(f["x_meas"]) == 8 and len(f["u"]) == 4 and isinstance(f["plan"], list)

    def broken(frame: dict[str, Any]) -> None:
        raise RuntimeError("consumer bug")

    assert len(run_closed_loop(RelaxPlant(), Recorder(), REF, control_dt=0.02, on_frame=broken).t) == 100


def test_preview_passes_the_reference_along_the_horizon() -> None:
    rec = Recorder()
    rec.config = NEMPCConfig(horizon=3)  # type: ignore[attr-defined]
    sine = SineReference((0.5, 0.5), (0.5, 0.5), 1.0)
    run_closed_loop(RelaxPlant(), rec, sine, control_dt=0.02, preview=True)
    g = rec.goals[10]
    assert g.shape == (3, 8)
    assert np.allclose(g[:, 6:], sine.angles(0.2 + 0.02 * np.arange(1, 4)))
    run_closed_loop(RelaxPlant(), rec, sine, control_dt=0.02, preview=False)
    assert rec.goals[-1].shape == (8,)


def test_bad_arguments_are_rejected() -> None:
    with pytest.raises(ValueError, match="control_dt"):
        run_closed_loop(RelaxPlant(), Recorder(), REF, control_dt=0.0105)
    with pytest.raises(ValueError, match="mode"):
        run_closed_loop(RelaxPlant(), Recorder(), REF, control_dt=0.01, mode="fast")  # type: ignore[arg-type]


def test_stop_event_ends_the_run_early() -> None:
    stop = threading.Event()
    stop.set()
    assert len(run_closed_loop(RelaxPlant(), Recorder(), REF, control_dt=0.02, stop=stop).t) == 0
