"""ProcessClockPlant: a simulated plant on the wall clock in its own process, with the WallClockPlant's API."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from core.experiments.runner import run_closed_loop
from core.hardware.plant_process import ProcessClockPlant
from core.plants.rig import RigConfig, RigPlant
from tests.experiments.test_realtime_loop import REF, RampPlanner


def test_the_rig_steps_in_its_own_process_and_follows_the_commands_sent() -> None:
    plant = ProcessClockPlant(RigPlant(RigConfig(l5_sensing=False), seed=2))
    first = plant.reset()
    try:
        pid = plant.pid
        assert pid is not None and pid != os.getpid()
        m0 = plant.latest()
        # the reset's state, or (a loaded machine: the receiver runs from the reset on) a newer one already
        assert m0.seq >= 1 and m0.truth is not None and m0.t >= first.t
        assert m0.t > first.t or np.allclose(m0.x, first.x)
        # the child publishes on its own: newer states arrive without anything sent
        m1 = plant.wait_newer(m0.seq, timeout=10.0)
        assert m1 is not None and m1.seq > m0.seq and m1.t > m0.t and m1.t_recv >= m0.t_recv
        sent = plant.actuate(np.array([390.0, 8.0, 8.0, 500.0]), state_seq=m1.seq, hold_s=0.3)
        assert sent.u.tolist() == [390.0, 8.0, 8.0, 400.0]  # clamped to the safe range before it leaves
        deadline = time.monotonic() + 20.0  # 0.6 s of plant time, however busy the machine
        while plant.latest().t < m1.t + 0.6 and time.monotonic() < deadline:
            time.sleep(0.02)
        m2 = plant.latest()
        assert m2.x[0] > first.x[0] + 50 and m2.x[3] > first.x[3] + 50  # chambers 1 and 4 filled
        assert plant.ground_truth() is not None and len(plant.command_log) == 1
        assert plant.describe()["wall_clock"]["process"] is True  # type: ignore[index]
    finally:
        plant.stop_clock()
    stats = plant.stats()
    assert stats["process"] is True and stats["states"] >= m2.seq and stats["slip_s"] >= 0
    assert plant.pid is None
    with pytest.raises(RuntimeError, match="before reset"):
        plant.actuate(np.full(4, 100.0), state_seq=0, hold_s=0.0)


def test_a_real_time_run_against_a_plant_in_its_own_process() -> None:
    res = run_closed_loop(
        RigPlant(),
        RampPlanner(sleep_s=0.03, dt=0.02),
        REF,
        duration_s=0.4,
        control_dt=0.02,
        mode="realtime",
        planning="async",
        max_plan_age_s=1.0,
        plant_process=True,
    )
    assert "safety_stop" not in res.meta and res.meta["clock"] == "wall"
    assert res.meta["wall_clock"]["process"] is True and res.meta["wall_clock"]["states"] > len(res.t) / 2
    assert res.meta["plant"]["kind"] == "rig" and res.meta["plant"]["wall_clock"]["process"] is True
    assert len(res.t) >= 3 and res.latency_s is not None and np.all(res.latency_s >= 0.03)
    assert res.x_true is not None and np.all(np.isfinite(res.x_meas)) and res.u.min() >= 8


def test_plant_process_is_a_real_time_option_of_a_simulated_plant() -> None:
    from pydantic import ValidationError

    from core.experiments.spec import ExperimentSpec

    ok = ExperimentSpec.model_validate({"mode": "realtime", "planning": "async", "plant_process": True})
    assert ok.plant_process is True
    with pytest.raises(ValidationError, match="plant_process"):
        ExperimentSpec.model_validate(
            {"plant_process": True}
        )  # simulated time: nothing runs on the wall clock
