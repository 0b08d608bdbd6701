"""RunControl: planner settings, the planner and the model change between two steps of a running experiment, and
the time series and the record show each change at the step it took effect."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from core.control import NEMPC, NEMPCConfig
from core.control.mppi import MPPIConfig
from core.experiments.control import ForkPoint, RunControl, run_branch
from core.experiments.references import StepReference
from core.experiments.runner import run_closed_loop
from tests.experiments.conftest import RelaxModel, RelaxPlant

REF = StepReference([[0.3, -0.2], [-0.2, 0.4]], hold_s=0.3)
CFG = NEMPCConfig(population=48, horizon=4, dt=0.02, control_dt=0.02, seed=3)


class TriggerPlant(RelaxPlant):
    """Calls ``actions[n]()`` right after its n-th control step (on the loop's thread: deterministic)."""

    def __init__(self, actions: dict[int, object]) -> None:
        super().__init__()
        self.actions = actions
        self.n_steps = 0

    def step(self, u: np.ndarray, duration: float):  # type: ignore[no-untyped-def]
        out = super().step(u, duration)
        self.n_steps += 1
        act = self.actions.get(self.n_steps)
        if callable(act):
            act()
        return out


def _run(control: RunControl, plant: RelaxPlant, model: RelaxModel | None = None, **kw):  # type: ignore[no-untyped-def]
    model = model or RelaxModel()
    ctrl = control.wrap(NEMPC(model, CFG), model=model)
    return run_closed_loop(plant, ctrl, REF, duration_s=0.6, control_dt=0.02, control=control, **kw), ctrl


def test_a_weight_change_takes_effect_in_place_at_the_next_step_and_is_recorded() -> None:
    control = RunControl()
    q = (0.0, 0.0, 0.0, 0.0, 0.2, 0.2, 80.0, 80.0)
    plant = TriggerPlant({10: lambda: control.update_planner({"q": q}, source="test")})
    res, ctrl = _run(control, plant)
    sv = res.settings_version
    assert sv is not None and res.planner is not None
    assert (sv[:10] == 0).all() and (sv[10:] == 1).all()  # step 10 is the first computed after the request
    assert set(res.planner) == {"nempc"}
    (ev,) = res.meta["events"]
    assert ev["step"] == 10 and ev["kind"] == "settings" and ev["in_place"] and ev["source"] == "test"
    assert ev["t"] == pytest.approx(res.t[10])
    assert ctrl.config.q == q and res.meta["controller_final"]["q"] == list(q)
    assert tuple(res.meta["controller"]["q"]) == CFG.q  # what the run started with stays recorded
    cols = res.columns()
    assert cols["settings_version"][10] == 1 and cols["planner"][0] == "nempc"


def test_switching_the_planner_builds_the_new_one_and_keeps_bounds_and_the_last_input() -> None:
    control = RunControl()
    plant = TriggerPlant(
        {8: lambda: control.update_planner({"planner": "mppi", "samples": 64, "u_max": 300.0})}
    )
    res, ctrl = _run(control, plant)
    assert list(res.planner[:8]) == ["nempc"] * 8 and set(res.planner[8:]) == {"mppi"}
    assert isinstance(ctrl.config, MPPIConfig) and ctrl.config.samples == 64
    assert not hasattr(ctrl.config, "population")
    # the shared fields carry over, the new bound holds from the switch on
    assert ctrl.config.seed == CFG.seed and ctrl.config.horizon == CFG.horizon
    assert np.all(res.u[8:] <= 300.0 + 1e-9) and np.all(res.u >= 8.0)
    assert not res.meta["events"][0]["in_place"]


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"horizon": 7}, "horizon"),
        ({"control_dt": 0.01}, "control_dt"),
        ({"q": [1.0, 2.0]}, "q"),
        ({"population": 2}, "population"),
        ({"no_such_field": 1}, "no_such_field"),
        ({"planner": "nope"}, "planner"),
    ],
)
def test_a_bad_change_is_refused_naming_the_field_and_nothing_changes(changes: dict, field: str) -> None:
    control = RunControl()
    control.wrap(NEMPC(RelaxModel(), CFG), model=RelaxModel())
    with pytest.raises(ValueError, match=field):
        control.update_planner(changes)
    assert control.config == CFG and control._pending == []


def test_a_change_before_the_planner_is_bound_is_refused() -> None:
    with pytest.raises(ValueError, match="planner"):
        RunControl().update_planner({"q": CFG.q})


def test_a_model_swap_keeps_the_planner_and_its_warm_start() -> None:
    control = RunControl()
    other = RelaxModel(gain=0.006)
    plant = TriggerPlant({12: lambda: control.swap_model(other, label="model 2", record_id=2)})
    res, ctrl = _run(control, plant)
    mv = res.model_version
    assert mv is not None and (mv[:12] == 0).all() and (mv[12:] == 1).all()
    planner = ctrl.planner
    assert planner.model is other and isinstance(planner, NEMPC)
    (ev,) = res.meta["events"]
    assert ev["kind"] == "model" and ev["step"] == 12 and ev["model"] == "model 2" and ev["record_id"] == 2


def test_a_fork_at_a_swap_branches_from_the_run_s_own_state_and_changes_nothing_of_it() -> None:
    """The paired swap check's basis: a branch with the swapped-in model repeats the run step for step, a branch
    with the model it replaced repeats a run without the swap, and forking leaves the run as it was."""
    other = RelaxModel(gain=0.006)

    def run(swap: bool, fork: bool) -> tuple:
        control = RunControl()
        points: list[ForkPoint] = []
        if fork:
            control.add_fork_sink(points.append)
        act = (lambda: control.swap_model(other, label="model 2")) if swap else None
        res, _ = _run(control, TriggerPlant({12: act}))
        return res, points

    forked, points = run(swap=True, fork=True)
    plain, _ = run(swap=True, fork=False)
    unswapped, _ = run(swap=False, fork=False)
    (pt,) = points  # one swap, one fork, before the step that applies it
    assert pt.k == 12 and pt.t == pytest.approx(0.24) and pt.model is other and pt.version == 1
    np.testing.assert_array_equal(forked.u, plain.u)  # forking changed nothing of the run
    np.testing.assert_array_equal(forked.q, plain.q)
    with_swap = run_branch(pt, other, 0.2)
    assert with_swap["t"] == pytest.approx(forked.t[12:22])
    np.testing.assert_allclose(with_swap["u"], forked.u[12:22], rtol=0, atol=1e-9)
    np.testing.assert_allclose(with_swap["q"], forked.q[12:22], rtol=0, atol=1e-12)
    kept = run_branch(pt, None, 0.2)  # the same point again: each branch starts from its own copies
    np.testing.assert_allclose(kept["u"], unswapped.u[12:22], rtol=0, atol=1e-9)
    assert np.abs(kept["u"] - with_swap["u"]).max() > 1.0  # the models differ, and so do the commands (kPa)
    np.testing.assert_allclose(run_branch(pt, other, 0.2)["u"], with_swap["u"], rtol=0, atol=0)
    tail = run_branch(pt, other, 1.0)  # longer than the run has left: it ends where the run ended
    assert pt.duration == pytest.approx(0.6) and len(tail["t"]) == len(forked.t) - 12
    np.testing.assert_allclose(tail["u"], forked.u[12:], rtol=0, atol=1e-9)


def test_a_reseeded_branch_starts_from_the_same_state_with_other_planner_draws() -> None:
    """``reseed`` draws the planner's random numbers from another seed: the same state, other commands; the same
    seed twice gives the same branch; a planner without a generator is refused naming ``reseed``."""
    other = RelaxModel(gain=0.006)
    control = RunControl()
    points: list[ForkPoint] = []
    control.add_fork_sink(points.append)
    _run(control, TriggerPlant({12: lambda: control.swap_model(other, label="model 2")}))
    (pt,) = points
    same = run_branch(pt, other, 0.2)
    a = run_branch(pt, other, 0.2, reseed=7)
    b = run_branch(pt, other, 0.2, reseed=7)
    c = run_branch(pt, other, 0.2, reseed=8)
    np.testing.assert_array_equal(a["u"], b["u"])
    assert np.abs(a["u"] - same["u"]).max() > 0 and np.abs(a["u"] - c["u"]).max() > 0
    np.testing.assert_array_equal(a["t"], same["t"])
    np.testing.assert_array_equal(run_branch(pt, other, 0.2)["u"], same["u"])  # reseeding touched no copy

    class NoGenerator:
        pass

    with pytest.raises(ValueError, match="reseed"):
        run_branch(ForkPoint(**{**pt.__dict__, "planner": NoGenerator()}), other, 0.2, reseed=1)


def test_a_run_without_a_swap_hands_the_fork_sink_nothing() -> None:
    control = RunControl()
    points: list[ForkPoint] = []
    control.add_fork_sink(points.append)
    q = (0.0, 0.0, 0.0, 0.0, 0.2, 0.2, 80.0, 80.0)
    res, _ = _run(control, TriggerPlant({5: lambda: control.update_planner({"q": q})}))
    assert points == [] and [e["kind"] for e in res.meta["events"]] == [
        "settings"
    ]  # a settings change: no fork


def test_a_swap_to_a_model_of_another_step_is_refused_at_once() -> None:
    class Slow(RelaxModel):
        dt = 0.05

    control = RunControl()
    control.wrap(NEMPC(RelaxModel(), CFG), model=RelaxModel())
    with pytest.raises(ValueError, match="dt"):
        control.swap_model(Slow(), label="bad")
    assert control._pending == []


def test_a_swap_during_an_asynchronous_real_time_run_loses_no_tick() -> None:
    control = RunControl()
    model = RelaxModel()
    ctrl = control.wrap(NEMPC(model, CFG), model=model)
    timer = threading.Timer(0.3, lambda: control.swap_model(RelaxModel(gain=0.005), label="refit"))
    timer.start()
    try:
        res = run_closed_loop(
            RelaxPlant(), ctrl, REF, duration_s=0.8, control_dt=0.02, mode="realtime", planning="async",
            max_plan_age_s=5.0, control=control,
        )  # fmt: skip
    finally:
        timer.cancel()
    assert "safety_stop" not in res.meta
    assert len(res.t) + res.metrics["ticks_skipped"] == res.metrics["control_ticks"]  # every tick accounted
    mv = res.model_version
    assert mv is not None and mv[0] == 0 and mv[-1] == 1 and np.all(np.diff(mv) >= 0)
    (ev,) = res.meta["events"]
    assert ev["step"] == int(np.flatnonzero(mv == 1)[0])


def test_pause_holds_a_simulated_run_between_steps_and_resume_finishes_it() -> None:
    control = RunControl()
    control.pause()
    plant = TriggerPlant({})
    t0 = time.perf_counter()
    timer = threading.Timer(0.4, control.resume)
    timer.start()
    res, _ = _run(control, plant)
    assert time.perf_counter() - t0 >= 0.4  # nothing ran before the resume
    assert len(res.t) == 30


def test_a_realtime_factor_paces_plant_time_to_the_wall_clock() -> None:
    control = RunControl()
    control.set_realtime_factor(2.0)  # 0.6 s of plant time in at least 0.3 s
    t0 = time.perf_counter()
    res, _ = _run(control, TriggerPlant({}))
    assert time.perf_counter() - t0 >= 0.6 / 2.0 - 0.02 - 0.01
    assert len(res.t) == 30
    for bad in (0.0, -1.0, float("inf"), 1e4):
        with pytest.raises(ValueError, match="realtime_factor"):
            control.set_realtime_factor(bad)
