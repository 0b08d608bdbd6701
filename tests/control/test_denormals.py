"""Subnormal floats are flushed to zero where the controller plans (core.parallel.flush_denormals): on the calling
thread, on the threads it starts afterwards, and on the threads that run a closed loop's controller steps, in the
synchronous and the asynchronous loop. Subnormal arithmetic cost a planner 5× its generation time (docs/realtime.md).
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from core.experiments.references import StepReference
from core.experiments.runner import run_closed_loop
from core.parallel import flushing_denormals
from tests.experiments.conftest import RelaxPlant

PROBE = """
import json, threading
from core.parallel import flush_denormals, flushing_denormals as flushes
out = {"before": flushes()}
seen = {}
def child():
    seen["unflushed_thread"] = flushes()
t = threading.Thread(target=child); t.start(); t.join()
out["supported"] = flush_denormals()
out["after"] = flushes()
def child2():
    seen["started_after"] = flushes()
t = threading.Thread(target=child2); t.start(); t.join()
out.update(seen)
print(json.dumps(out))
"""


def test_flush_denormals_holds_on_the_calling_thread_and_the_threads_it_starts_after() -> None:
    # a fresh process: this one's threads may already flush (the closed loops of other tests set it)
    done = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120, check=True
    )
    got = json.loads(done.stdout.strip().splitlines()[-1])
    if not got["supported"]:
        pytest.skip("this CPU has no flush-to-zero mode")
    assert got["before"] is False and got["unflushed_thread"] is False  # subnormals kept by default
    assert got["after"] is True and got["started_after"] is True


class ProbePlanner:
    """A one-input controller that records, at every step, whether its thread flushes subnormals."""

    def __init__(self) -> None:
        self.config = SimpleNamespace(horizon=3, dt=0.02)
        self.seen: list[bool] = []
        self.threads: set[str] = set()
        self.last_plan = SimpleNamespace(u=np.full((3, 4), 50.0), angles=np.zeros((4, 2)))
        self.last_cost = 0.0

    def reset(self, x0: np.ndarray | None = None) -> None:
        self.seen.clear()

    def step(self, x_meas: np.ndarray, x_goal: np.ndarray) -> np.ndarray:
        self.seen.append(flushing_denormals())
        self.threads.add(threading.current_thread().name)
        time.sleep(0.002)
        return self.last_plan.u[0].copy()


@pytest.mark.parametrize(("mode", "planning"), [("simulated", "sync"), ("realtime", "async")])
def test_the_controller_steps_on_a_thread_that_flushes_subnormals(mode: str, planning: str) -> None:
    ctrl = ProbePlanner()
    box: dict[str, object] = {}

    def run() -> None:  # on a thread of its own, as a service's job or a script's thread would call it
        try:
            box["res"] = run_closed_loop(RelaxPlant(), ctrl, StepReference([[0.2, 0.1]], hold_s=0.3),
                                         duration_s=0.3, control_dt=0.02, mode=mode, planning=planning)  # fmt: skip
            box["after"] = flushing_denormals()
        except BaseException as exc:  # surfaced below
            box["error"] = exc

    t = threading.Thread(target=run, name="caller")
    t.start()
    t.join(120)
    assert "error" not in box, box.get("error")
    assert ctrl.seen and all(ctrl.seen), ctrl.seen
    assert box["after"] is False  # the caller's thread is left as it was
    assert ctrl.threads == ({"caller"} if planning == "sync" else {"planner"}), ctrl.threads


class ProbePlant(RelaxPlant):
    """RelaxPlant that says in its description whether the process describing it flushes subnormals."""

    def describe(self) -> dict[str, object]:
        return {**super().describe(), "flushes_subnormals": flushing_denormals()}


def test_a_plant_in_its_own_process_steps_with_subnormals_flushed() -> None:
    from core.hardware.plant_process import ProcessClockPlant

    plant = ProcessClockPlant(ProbePlant())
    plant.reset()
    try:
        described = plant.describe()
    finally:
        plant.stop_clock()
    # the description is made in the child process, after its start
    assert described["flushes_subnormals"] is True, described
