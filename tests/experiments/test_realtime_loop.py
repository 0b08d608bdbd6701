"""The real-time loop on a simulated plant in wall-clock time: the asynchronous planner (MuJoCo MPC's), the plan's
time axis, the stale-plan stop, the warm start's shift, and the synchronous loop's tick skipping.

Bounds are by work (what was computed from what, which input a plan gives for its age), not by wall time, except
where the point of the test is the rate; there the bound is loose and the synchronous loop's own bound is exact.
"""

from __future__ import annotations

import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from core.control import NEMPC, NEMPCConfig
from core.experiments.references import StepReference
from core.experiments.runner import WARMUP_GENERATIONS, run_closed_loop
from core.hardware.realtime import WallClockPlant
from tests.experiments.conftest import RelaxModel, RelaxPlant

REF = StepReference([[0.3, -0.2], [-0.2, 0.4]], hold_s=0.5)


class RampPlanner:
    """A controller with a plan: u[i] = 100 + 50·i kPa on chamber 1 over the horizon (dt 0.05 s), computed in
    ``sleep_s``; records the seq-free state it saw (its angle u encodes nothing; the log is by generation)."""

    def __init__(
        self, sleep_s: float, horizon: int = 4, dt: float = 0.05, stall_after: int | None = None
    ) -> None:
        self.config = SimpleNamespace(horizon=horizon, dt=dt)
        self.sleep_s, self.stall_after = sleep_s, stall_after
        self.calls = 0
        u = np.full((horizon, 4), 8.0)
        u[:, 0] = 100.0 + 50.0 * np.arange(horizon)
        self.last_plan = SimpleNamespace(u=u, angles=np.zeros((horizon + 1, 2)))
        self.last_cost = 0.0

    def reset(self, x0: np.ndarray | None = None) -> None:
        self.calls = 0

    def step(self, x_meas: np.ndarray, x_goal: np.ndarray) -> np.ndarray:
        self.calls += 1
        time.sleep(self.sleep_s if self.stall_after is None or self.calls <= self.stall_after else 0.6)
        return self.last_plan.u[0].copy()


def test_async_actuation_runs_every_tick_and_applies_the_plan_for_its_age() -> None:
    ctrl = RampPlanner(sleep_s=0.12)  # 6 control periods per plan
    res = run_closed_loop(
        RelaxPlant(),
        ctrl,
        REF,
        duration_s=1.0,
        control_dt=0.02,
        mode="realtime",
        planning="async",
        max_plan_age_s=0.6,  # the default is the horizon (0.2 s): a plan is up to 2 compute times old
    )
    assert "safety_stop" not in res.meta and res.meta["planning"] == "async"
    n = len(res.t)
    assert n + res.metrics["ticks_skipped"] == res.metrics["control_ticks"]  # every tick is accounted for
    # ... and most were sent, from the first plan (the clock's start) on: a slow planner costs plan age, not
    # actuation (the synchronous loop manages one step per 0.12 s)
    assert n >= 0.75 * (1.0 - res.t[0]) / 0.02
    assert res.metrics["planner_generations"] < n / 3
    assert res.latency_s is not None and res.plan_age_s is not None and res.state_seq is not None
    # each tick sends the plan's input for its age: u[floor(age / dt)] (held past the end)
    idx = np.round((res.u[:, 0] - 100.0) / 50.0)
    expect = np.minimum(np.floor(res.plan_age_s / 0.05), 3)  # the last input is held past the plan's end
    near_edge = np.abs(res.plan_age_s / 0.05 - np.round(res.plan_age_s / 0.05)) < 0.04  # within 2 ms
    assert np.all((idx == expect) | near_edge)
    assert set(idx) >= {2.0}  # plans older than two of their steps were applied as such
    # latency includes the compute (0.12 s) and the plan's age; a plan's rows name one state
    assert np.all(res.latency_s >= 0.12) and np.all(res.latency_s >= res.plan_age_s)
    assert len(np.unique(res.state_seq)) <= res.metrics["planner_generations"]
    for key in ("plan_age_p99_ms", "latency_median_ms", "jitter_p99_ms", "deadline_misses"):
        assert key in res.metrics and np.isfinite(res.metrics[key])
    cols = res.columns()
    assert {"plan_age_s", "latency_s", "deadline_miss", "state_seq"} <= set(cols)


class LeadPlanner(RampPlanner):
    """RampPlanner with a model to predict by: ``predict_ahead`` records (x, u, lead) and returns x with chamber 1
    set to 1000 + lead kPa (a marker), so the test sees which state each step planned from."""

    def __init__(self, sleep_s: float) -> None:
        super().__init__(sleep_s)
        self.predicted: list[tuple[np.ndarray, np.ndarray, float]] = []
        self.seen: list[np.ndarray] = []

    def predict_ahead(self, x: np.ndarray, u: np.ndarray, lead_s: float) -> np.ndarray:
        self.predicted.append((np.array(x), np.array(u), float(lead_s)))
        out = np.array(x, dtype=float)
        out[0] = 1000.0 + lead_s
        return out

    def step(self, x_meas: np.ndarray, x_goal: np.ndarray) -> np.ndarray:
        self.seen.append(np.array(x_meas, dtype=float))
        return super().step(x_meas, x_goal)


@pytest.mark.parametrize("compensate", [True, False])
def test_delay_compensation_plans_from_the_state_predicted_at_the_plans_first_tick(compensate: bool) -> None:
    ctrl = LeadPlanner(sleep_s=0.03)  # 1.5 control periods per plan
    res = run_closed_loop(
        RelaxPlant(),
        ctrl,
        REF,
        duration_s=1.0,
        control_dt=0.02,
        mode="realtime",
        planning="async",
        max_plan_age_s=0.6,
        delay_compensation=compensate,
    )
    assert "safety_stop" not in res.meta and res.meta["delay_compensation"] is compensate
    assert res.plan_lead_s is not None and "plan_lead_s" in res.columns()
    assert res.plan_age_s is not None and res.latency_s is not None and res.send_lag_s is not None
    idx = np.round((res.u[:, 0] - 100.0) / 50.0)
    if not compensate:  # planned from the measured state, applied for its age
        assert ctrl.predicted == [] and np.all(res.plan_lead_s == 0) and all(x[0] < 500 for x in ctrl.seen)
        return
    # every step after the warm-up (before the actuation clock starts there is no tick to aim at) planned from a
    # prediction
    assert len(ctrl.predicted) >= len(ctrl.seen) - WARMUP_GENERATIONS - 1 >= 10
    marked = [x[0] for x in ctrl.seen if x[0] >= 1000]
    assert len(marked) == len(ctrl.predicted)
    for (_, u, lead), got in zip(ctrl.predicted, marked, strict=True):
        assert got == pytest.approx(1000.0 + lead)
        # the inputs to predict under: the applied plan's, one per model step up to the lead, from its ramp
        assert len(u) == max(1, int(np.ceil(lead / 0.05 - 1e-9)))
        assert set(np.round((u[:, 0] - 100.0) / 50.0)) <= {0.0, 1.0, 2.0, 3.0} and np.all(
            np.diff(u[:, 0]) >= 0
        )
    # each lead ends on a tick of the actuation grid: tick − arrival = latency − send lag, a whole number of
    # periods away from the lead for every row of that plan ...
    lead = res.plan_lead_s
    tick_after_arrival = res.latency_s - res.send_lag_s
    on = lead > 0
    assert on.sum() > 0.8 * len(lead)
    periods = (tick_after_arrival[on] - lead[on]) / 0.02
    np.testing.assert_allclose(periods, np.round(periods), atol=1e-6)
    # ... and mostly the tick the plan was first applied at (aimed at from the last generations' time)
    first_rows = np.flatnonzero(on & np.r_[True, np.diff(res.state_seq) != 0])
    hit = np.abs(tick_after_arrival[first_rows] - lead[first_rows]) < 1e-6
    assert hit.mean() >= 0.5
    # a tick applies the plan's input for its time after the lead: u[floor((age − lead) / dt)], held at both ends
    expect = np.clip(np.floor(np.maximum(res.plan_age_s - lead, 0) / 0.05), 0, 3)
    near_edge = np.abs((res.plan_age_s - lead) / 0.05 - np.round((res.plan_age_s - lead) / 0.05)) < 0.04
    assert np.all((idx == expect) | near_edge)
    assert (
        res.metrics["plan_lead_median_ms"] > 20
    )  # at least the compute (30 ms) minus a state's age, to a tick


def test_predict_ahead_is_the_models_steps_then_linear_within_the_last() -> None:
    model = RelaxModel()
    ctrl = NEMPC(model, NEMPCConfig(population=16, seed=0))
    x = np.array([100.0, 50.0, 80.0, 20.0, 0.0, 0.0, 0.1, -0.05])
    u = np.array([[300.0, 8.0, 200.0, 50.0], [8.0, 300.0, 50.0, 200.0]])
    np.testing.assert_allclose(ctrl.predict_ahead(x, u, 0.0), x, atol=1e-6)
    xt = torch.tensor(x, dtype=torch.float32)[None]
    x1 = model.step(xt, torch.tensor(u[:1], dtype=torch.float32))
    x2 = model.step(x1, torch.tensor(u[1:], dtype=torch.float32))
    np.testing.assert_allclose(ctrl.predict_ahead(x, u, 0.02), x1[0].numpy(), rtol=1e-5, atol=1e-6)
    want = x1 + 0.25 * (x2 - x1)  # 0.025 s = one step and a quarter of the next
    np.testing.assert_allclose(ctrl.predict_ahead(x, u, 0.025), want[0].numpy(), rtol=1e-5, atol=1e-6)
    x3 = model.step(x2, torch.tensor(u[1:], dtype=torch.float32))  # past the inputs' end the last one is held
    np.testing.assert_allclose(ctrl.predict_ahead(x, u, 0.06), x3[0].numpy(), rtol=1e-5, atol=1e-5)


def test_sync_on_a_wall_clock_plant_skips_ticks_and_never_bursts() -> None:
    ctrl = RampPlanner(sleep_s=0.05)  # 2.5 periods per step
    plant = WallClockPlant(RelaxPlant())
    before = sys.getswitchinterval()
    # 1.5 s: at least 3 steps even when a loaded machine stretches each 50 ms step several times over
    res = run_closed_loop(plant, ctrl, REF, duration_s=1.5, control_dt=0.02, mode="realtime", planning="sync")
    # the GIL changes hands within 0.5 ms during the run; the interpreter's own interval is restored after it
    assert res.meta["gil_switch_interval_s"] == min(before, 5e-4) and sys.getswitchinterval() == before
    n = len(res.t)
    # each step takes at least its compute: at most one per 50 ms of wall time (a loaded machine's plant may step
    # slower than the wall clock, so the run may take longer than its 1.5 s of plant time)
    assert 3 <= n <= res.meta["wall_s"] / 0.05 + 1
    assert res.deadline_miss.all() and res.metrics["deadline_misses"] == n
    assert res.metrics["ticks_skipped"] >= 2 * (n - 1)  # a 50 ms step skips at least 2 of the 20 ms ticks
    assert n + res.metrics["ticks_skipped"] == res.metrics["control_ticks"]
    # the commands left one per step, each naming the state it was computed from (a new one each step)
    assert len(plant.command_log) == n and len(np.unique(res.state_seq)) == n
    assert np.all(np.diff(res.state_seq) > 0)
    assert res.latency_s is not None and np.all(res.latency_s >= 0.05)


def test_a_stale_plan_stops_the_run_holding_the_last_input() -> None:
    ctrl = RampPlanner(sleep_s=0.01, stall_after=3)  # then one step takes 0.6 s
    plant = WallClockPlant(RelaxPlant())
    res = run_closed_loop(
        plant,
        ctrl,
        REF,
        duration_s=5.0,
        control_dt=0.02,
        mode="realtime",
        planning="async",
        max_plan_age_s=0.25,
    )
    stop = res.meta["safety_stop"]
    assert stop["kind"] == "plan_stale" and stop["detail"]["age_s"] > 0.25
    assert 0 < len(res.t) < 5.0 / 0.02
    # the last command held the last input sent (no jump, no vent on a simulated plant)
    assert np.allclose(plant.command_log[-1][2], res.u[-1])
    assert np.all(res.plan_age_s <= 0.25 + 1e-9)
    assert len(res.t) + res.metrics["ticks_skipped"] == res.metrics["control_ticks"]  # a stop keeps the count


class UnevenWarmup(RampPlanner):
    """A RampPlanner whose first generations take the given times (s), then ``sleep_s`` each: a model warming up."""

    def __init__(self, first: list[float], sleep_s: float) -> None:
        super().__init__(sleep_s)
        self.first = first

    def step(self, x_meas: np.ndarray, x_goal: np.ndarray) -> np.ndarray:
        self.calls += 1
        time.sleep(self.first[self.calls - 1] if self.calls <= len(self.first) else self.sleep_s)
        return self.last_plan.u[0].copy()


def test_the_clock_starts_only_after_warm_generations_in_a_row() -> None:
    """Slow, uneven first generations (the third just under the stale bound, the fifth over it) do not start the
    clock: it waits for WARMUP_GENERATIONS in a row within WARMUP_AGE_SHARE of the bound, and the run completes."""
    from core.experiments.runner import WARMUP_AGE_SHARE

    max_age = 0.3
    ctrl = UnevenWarmup([0.01, 0.2, 0.24, 0.01, 0.4, 0.01], sleep_s=0.01)
    res = run_closed_loop(
        RelaxPlant(),
        ctrl,
        REF,
        duration_s=0.4,
        control_dt=0.02,
        mode="realtime",
        planning="async",
        max_plan_age_s=max_age,
    )
    assert "safety_stop" not in res.meta
    # the first tick applied a plan of a warm generation (after the fifth's 0.4 s), never the 0.24 s one
    assert res.step_time_s[0] <= WARMUP_AGE_SHARE * max_age
    assert len(res.t) == round(0.4 / 0.02) and ctrl.calls >= len(ctrl.first) + WARMUP_GENERATIONS


def test_async_nempc_tracks_and_its_warm_start_shifts_by_the_elapsed_time() -> None:
    cfg = NEMPCConfig(population=64, knots=3, control_dt=0.01, seed=0)
    ctrl = NEMPC(RelaxModel(), cfg)
    # the shift for the configured period is NEMPC's own; another elapsed time moves the knots by that much
    setter = ctrl.set_warm_start_shift
    own = ctrl.w_shift.clone()
    setter(cfg.control_dt)
    torch.testing.assert_close(ctrl.w_shift, own)
    setter(0.03)
    knots = torch.arange(cfg.knots, dtype=torch.float32).repeat(4, 1).T[None]  # (1, K, 4) ramp
    shifted = torch.einsum("jk,nkc->njc", ctrl.w_shift, knots)[0, :, 0]
    pos = torch.linspace(0, cfg.horizon - 1, cfg.knots) + 0.03 / cfg.dt
    spacing = (cfg.horizon - 1) / (cfg.knots - 1)
    torch.testing.assert_close(shifted, (pos / spacing).clamp(max=cfg.knots - 1))
    ctrl.w_shift = own
    frames: list[dict] = []
    res = run_closed_loop(
        RelaxPlant(),
        ctrl,
        REF,
        duration_s=0.8,
        control_dt=0.01,
        mode="realtime",
        planning="async",
        max_plan_age_s=1.0,
        on_frame=frames.append,
    )
    torch.testing.assert_close(ctrl.w_shift, own)  # the controller's own shift again after the run
    # live frames carry the timing, and the elite paths the planner gathered on its own thread
    assert frames and {"plan_age_ms", "latency_ms", "deadline_misses"} <= set(frames[-1]["metrics"])
    assert any(len(f.get("elites", [])) > 0 for f in frames)
    assert "safety_stop" not in res.meta
    assert res.x_true is not None and res.meta["scored_on"] == "true"
    # it tracks (holding 8 kPa the error would stay ≥ 0.36 rad; simulated time: < 0.02; this shared machine's
    # load shows as plan age, hence the loose bound)
    assert res.metrics["median_error"] < 0.2
    assert res.metrics["planner_generations"] >= 10


def test_bad_realtime_arguments_name_the_field() -> None:
    with pytest.raises(ValueError, match="planning"):
        run_closed_loop(RelaxPlant(), RampPlanner(0), REF, mode="realtime", planning="later")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="planning"):
        run_closed_loop(RelaxPlant(), RampPlanner(0), REF, planning="async")
    with pytest.raises(ValueError, match="max_plan_age_s"):
        run_closed_loop(
            RelaxPlant(), RampPlanner(0), REF, mode="realtime", planning="async", max_plan_age_s=float("nan")
        )
    with pytest.raises(ValueError, match="plant"):
        WallClockPlant(WallClockPlant(RelaxPlant()))
    # a planner that can never be fresh enough: said so, after the timeout, naming the bound
    with pytest.raises(RuntimeError, match="max_plan_age_s"):
        run_closed_loop(
            RelaxPlant(),
            RampPlanner(0.2),
            REF,
            mode="realtime",
            planning="async",
            max_plan_age_s=0.05,
            first_plan_timeout_s=0.5,
        )


@pytest.mark.parametrize("kind", ["rig", "learned"])
def test_the_rig_and_the_learned_plant_run_in_wall_clock_time(
    kind: str, request: pytest.FixtureRequest
) -> None:
    """Asynchronous planning against the rig (1 ms dynamics, its own irregular sensor samples) and the learned
    plant (0.02 s steps), each stepped by a WallClockPlant; scored on their truth where they have one."""
    from core.plants.base import Plant

    plant: Plant
    if kind == "rig":
        from core.plants.rig.plant import RigPlant

        plant = RigPlant()
    else:
        from core.learning.dlmpc import load_dlmpc
        from core.learning.plant import LearnedPlant

        plant = LearnedPlant(load_dlmpc(request.getfixturevalue("dlmpc_dir"), with_error=False))
    ctrl = RampPlanner(sleep_s=0.03, dt=0.02)
    res = run_closed_loop(
        plant,
        ctrl,
        REF,
        duration_s=0.4,
        control_dt=0.02,
        mode="realtime",
        planning="async",
        max_plan_age_s=1.0,
    )
    assert "safety_stop" not in res.meta and res.meta["clock"] == "wall"
    assert res.meta["plant"]["kind"] == kind and "wall_clock" in res.meta
    assert len(res.t) >= 3 and np.all(np.diff(res.t) >= 0)
    assert res.latency_s is not None and np.all(res.latency_s >= 0.03)
    assert np.all(np.isfinite(res.x_meas)) and res.u.min() >= 8 and res.u.max() <= 400
    assert res.meta["wall_clock"]["states"] > len(res.t) / 2


def test_delay_compensation_is_an_asynchronous_option_everywhere() -> None:
    """The experiment spec and the pipeline refuse it outside the asynchronous loop, naming the field."""
    from pydantic import ValidationError

    from app.api.schemas.pipelines import PipelineCreate
    from core.experiments.spec import ExperimentSpec

    base = {"plant": {"plant": "analytical"}, "reference": {"kind": "random_steps", "n": 1, "hold_s": 1.0}}
    assert (
        ExperimentSpec.model_validate(base).delay_compensation is False
    )  # off by default (docs/realtime.md)
    on = ExperimentSpec.model_validate(
        {**base, "mode": "realtime", "planning": "async", "delay_compensation": True}
    )
    assert on.delay_compensation is True
    for bad in (
        {**base, "delay_compensation": True},
        {**base, "mode": "realtime", "delay_compensation": True},
    ):
        with pytest.raises(ValidationError, match="delay_compensation"):
            ExperimentSpec.model_validate(bad)
    with pytest.raises(ValidationError, match="delay_compensation"):
        PipelineCreate.model_validate({"preset": "smoke", "mode": "realtime", "delay_compensation": True})
    assert PipelineCreate.model_validate(
        {"preset": "smoke", "mode": "realtime", "planning": "async", "delay_compensation": True}
    ).delay_compensation


class FreezeProbe(RampPlanner):
    """RampPlanner that records the garbage collector's frozen-object count at each step."""

    def __init__(self) -> None:
        super().__init__(sleep_s=0.01)
        self.frozen: list[int] = []

    def step(self, x_meas: np.ndarray, x_goal: np.ndarray) -> np.ndarray:
        import gc

        self.frozen.append(gc.get_freeze_count())
        return super().step(x_meas, x_goal)


@pytest.mark.parametrize("planning", ["sync", "async"])
def test_a_real_time_run_keeps_the_heap_alive_at_its_start_out_of_the_collector(planning: str) -> None:
    """The heap alive when a real-time loop starts is frozen (``gc.freeze``: a full collection over it held the GIL
    for 144–280 ms and stopped an asynchronous run on a stale plan) and unfrozen when the run ends; simulated runs
    leave the collector alone."""
    import gc

    assert gc.get_freeze_count() == 0
    probe = FreezeProbe()
    run_closed_loop(RelaxPlant(), probe, REF, duration_s=0.3, control_dt=0.02, mode="realtime", planning=planning,
                    max_plan_age_s=0.6)  # fmt: skip
    assert probe.frozen and min(probe.frozen) > 1000  # every step: the interpreter's objects frozen
    assert gc.get_freeze_count() == 0  # and given back
    sim = FreezeProbe()
    run_closed_loop(RelaxPlant(), sim, REF, duration_s=0.1, control_dt=0.02)
    assert sim.frozen and max(sim.frozen) == 0
