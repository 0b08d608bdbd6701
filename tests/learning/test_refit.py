"""Online refit of N_err (core/learning/refit.py): the gate rejects a worse candidate and accepts a refit one, the
refit runs in another process, a refit candidate is hot-swapped during a real-time run without losing a tick, and
the adapter records every candidate, decision and swap at the step it took effect."""

from __future__ import annotations

import copy
import os
from concurrent.futures import Future

import numpy as np
import pytest
import torch

from core.control import NEMPC, NEMPCConfig
from core.experiments.control import RunControl
from core.experiments.references import StepReference
from core.experiments.runner import run_closed_loop
from core.learning import refit as rf
from core.learning.config import PaperNetConfig, Stage
from core.learning.data import WindowSet, standin_runs
from core.learning.networks import PaperNet, StepModel, last_layer, set_normalisation
from core.learning.train import normalisation_stats
from tests.experiments.conftest import RelaxModel, RelaxPlant

CFG = rf.RefitConfig(window_s=8.0, holdout_s=3.0, min_data_s=5.0, every_s=2.0, latency_s=1.0, replay_ratio=0.5,
                     stages=(Stage(horizon=5, epochs=12),), windows_per_epoch=512, lr=5e-3, patience=12, margin=0.05,
                     original_bound=100.0, seed=1, step_size=1.0, recheck_bound=None)  # fmt: skip
ROBOT_GAIN, MODEL_GAIN = 0.004, 0.003  # the robot has drifted away from the model's base
FIRST = 0.02  # rad: the first model's error on the original validation set (this base is exact there)


def _model(original: list) -> StepModel:
    """analytical-style base (RelaxModel at the old gain) + a near-zero N_err normalised on the original runs."""
    torch.manual_seed(0)
    err = PaperNet(PaperNetConfig(x_hidden=16, u_hidden=16, out_hidden=32))
    set_normalisation(err, normalisation_stats(WindowSet(original)))
    with (
        torch.no_grad()
    ):  # small, not zero: a trained N_err is never exactly zero (and gradients reach every layer)
        last_layer(err).weight.mul_(0.05)
        last_layer(err).bias.zero_()
    return StepModel(analytical=RelaxModel(gain=MODEL_GAIN), err=err, freeze_base=True).eval()


@pytest.fixture(scope="module")
def data() -> dict:
    original = standin_runs(RelaxModel(gain=MODEL_GAIN), 2, 12.0, seed=1, hold_s=(0.2, 0.8))
    recent = standin_runs(RelaxModel(gain=ROBOT_GAIN), 1, 10.0, seed=2, hold_s=(0.2, 0.8))[0]
    recent.x_true = None
    return {"original": original, "recent": recent, "model": _model(original)}


def _answer(data: dict) -> rf.RefitAnswer:
    rf._worker_init(data["original"], data["original"], CFG, None, FIRST)
    return rf.run_refit(rf.RefitRequest(1, 10.0, data["model"], data["recent"], seed=3))


def test_the_gate_rejects_a_deliberately_worse_candidate(data: dict) -> None:
    cur = data["model"]
    worse = copy.deepcopy(cur)
    with torch.no_grad():
        last_layer(worse.err).bias[4:8] = 1.0  # a wrong drift of the angles and their rates at every step
    _, hold = rf.split_recent(data["recent"], CFG.holdout_s)
    dec = rf.gate(worse, cur, [hold], data["original"], CFG)
    assert not dec.accepted and dec.candidate_recent > dec.current_recent
    assert "not 5 % below" in dec.reason
    same = rf.gate(copy.deepcopy(cur), cur, [hold], data["original"], CFG)
    assert not same.accepted  # no gain is not the required 5 % gain


def test_a_refit_candidate_passes_the_gate_and_the_original_bound_can_stop_it(data: dict) -> None:
    ans = _answer(data)
    dec = ans.decision
    assert dec.accepted, dec.reason
    assert dec.candidate_recent < 0.95 * dec.current_recent
    assert ans.info["recent_s"] == pytest.approx(7.0, abs=0.05) and ans.info["replay_s"] > 0
    # the same candidate against a bound of 1.01 × a first model that was perfect on the original set
    tight = CFG.model_copy(update={"original_bound": 1.01})
    _, hold = rf.split_recent(data["recent"], CFG.holdout_s)
    stopped = rf.gate(ans.candidate, data["model"], [hold], data["original"], tight, first_original=1e-6)
    assert not stopped.accepted and "original-set error" in stopped.reason
    # warm start: the candidate's N_sim-side base is the same object kind, its N_err moved, normalisation kept
    assert torch.equal(ans.candidate.err.state_mean, data["model"].err.state_mean)
    assert not torch.equal(last_layer(ans.candidate.err).weight, last_layer(data["model"].err).weight)


def test_the_refit_runs_in_another_process_started_before_the_first_request(data: dict) -> None:
    """The worker process is up, and initialised, once RefitWorker returns: the first request does not spawn it
    (a spawn blocks the submitting thread, the control loop, while the child imports torch)."""
    worker = rf.RefitWorker(data["original"], data["original"], CFG, first_original=FIRST)
    try:
        assert worker.pid != os.getpid() and list(worker._pool._processes) == [worker.pid]
        ans = worker.submit(rf.RefitRequest(1, 10.0, data["model"], data["recent"], seed=3)).result(
            timeout=600
        )
    finally:
        worker.close()
    assert ans.pid == worker.pid
    assert ans.decision.accepted == _answer(data).decision.accepted  # the same seed, the same verdict


def test_in_real_time_the_refit_worker_runs_below_the_control_loop_s_priority(data: dict) -> None:
    """latency_s None (answers on arrival, a robot): the worker's niceness is the control process's + 10."""
    cfg = CFG.model_copy(update={"latency_s": None})
    worker = rf.RefitWorker(data["original"], data["original"], cfg, first_original=FIRST)
    try:
        own = os.getpriority(os.PRIO_PROCESS, 0)
        assert os.getpriority(os.PRIO_PROCESS, worker.pid) == min(19, own + rf.REALTIME_WORKER_NICE)
    finally:
        worker.close()
    sim = rf.RefitWorker(data["original"], data["original"], CFG, first_original=FIRST)
    try:
        assert os.getpriority(os.PRIO_PROCESS, sim.pid) == os.getpriority(os.PRIO_PROCESS, 0)
    finally:
        sim.close()


PLANNER = NEMPCConfig(population=48, horizon=4, dt=0.02, control_dt=0.02, seed=3)
REF = StepReference([[0.3, -0.2], [-0.2, 0.4], [0.1, 0.3], [-0.3, -0.1], [0.2, 0.2]], hold_s=2.0)


def test_a_real_refit_candidate_swapped_during_an_asynchronous_real_time_run_loses_no_tick(
    data: dict,
) -> None:
    cand = _answer(data).candidate
    control = RunControl()
    model = data["model"]
    ctrl = control.wrap(NEMPC(model, PLANNER), model=model)
    import threading

    timer = threading.Timer(0.3, lambda: control.swap_model(cand, label="refit 1", source="refit"))
    timer.start()
    try:
        res = run_closed_loop(
            RelaxPlant(gain=ROBOT_GAIN), ctrl, REF, duration_s=0.8, control_dt=0.02, mode="realtime",
            planning="async", max_plan_age_s=5.0, control=control,
        )  # fmt: skip
    finally:
        timer.cancel()
    assert "safety_stop" not in res.meta
    assert len(res.t) + res.metrics["ticks_skipped"] == res.metrics["control_ticks"]
    mv = res.model_version
    assert mv is not None and mv[0] == 0 and mv[-1] == 1 and np.all(np.diff(mv) >= 0)
    (ev,) = res.meta["events"]
    assert ev["source"] == "refit" and ev["step"] == int(np.flatnonzero(mv == 1)[0])


def _adapting_run(data: dict, cfg: rf.RefitConfig, original_val: list) -> tuple:
    """A 9 s simulated run of NEMPC on the relaxing plant with an OnlineAdapter and a real RefitWorker (its gate's
    original validation runs ``original_val``): (result, adapter)."""
    control = RunControl()
    model = data["model"]
    worker = rf.RefitWorker(data["original"], original_val, cfg, first_original=FIRST)
    adapter = rf.OnlineAdapter(control, model, worker, cfg, 0.02)
    control.add_row_sink(adapter.on_row)
    ctrl = control.wrap(NEMPC(model, PLANNER), model=model)
    try:
        res = run_closed_loop(RelaxPlant(gain=ROBOT_GAIN), ctrl, REF, duration_s=9.0, control_dt=0.02,
                              control=control)  # fmt: skip
    finally:
        adapter.close()
        worker.close()
    return res, adapter


def test_the_adapter_refits_in_a_worker_records_every_decision_and_swaps_at_the_set_latency(
    data: dict,
) -> None:
    cfg = CFG.model_copy(update={"margin": 0.0})  # the gate's margin is tested above; here: any gain swaps
    res, adapter = _adapting_run(data, cfg, data["original"])
    assert len(res.t) == 450  # simulated time: every step ran, the loop waited for the worker where it had to
    refits = [e for e in res.meta["events"] if e["kind"] == "refit"]
    swaps = [e for e in res.meta["events"] if e["kind"] == "model"]
    assert len(refits) == len(adapter.history) >= 2  # requests at 5 s and 7 s of plant time (+1 s latency)
    assert all(e["pid"] != os.getpid() for e in refits)
    assert [e["t"] for e in refits] == pytest.approx([h["t_answer"] for h in adapter.history], abs=1e-9)
    assert all(res.t[e["step"]] == pytest.approx(e["t"], abs=1e-9) for e in refits)
    assert [h["t_request"] for h in adapter.history][:2] == pytest.approx([5.0, 7.0], abs=0.021)
    assert len(swaps) == sum(e["accepted"] for e in refits) >= 1, [e["reason"] for e in refits]
    for h, e in zip([h for h in adapter.history if h["decision"]["accepted"]], swaps, strict=True):
        # answered at t_request + latency (the row logged then); the swap is the next row's plan
        assert h["t_answer"] == pytest.approx(h["t_request"] + CFG.latency_s, abs=0.021)
        assert e["t"] == pytest.approx(h["t_answer"] + 0.02, abs=1e-6)
        assert res.model_version is not None and res.model_version[e["step"] - 1] == e["model_version"] - 1


def test_a_refit_that_fails_in_the_worker_is_recorded_and_the_run_goes_on(data: dict) -> None:
    """Original validation runs shorter than the gate's 2 s horizon make every refit raise in the worker: each
    answer is recorded as rejected with the worker's error, nothing is swapped, and every step of the run ran."""
    from core.data.format import Run

    short = [Run(r.t[:50], r.u[:50], r.x[:50], None, f"{r.name}[:1s]") for r in data["original"]]
    res, adapter = _adapting_run(data, CFG, short)
    model = data["model"]
    assert len(res.t) == 450 and len(adapter.history) >= 2  # answers at 6 s and 8 s
    for h in adapter.history:
        assert h["failed"] and not h["decision"]["accepted"]
        assert h["decision"]["reason"].startswith("the refit failed in the worker: runs: no run is longer")
    refits = [e for e in res.meta["events"] if e["kind"] == "refit"]
    assert len(refits) == len(adapter.history) and not any(e["accepted"] for e in refits)
    assert not [e for e in res.meta["events"] if e["kind"] == "model"] and adapter.model is model


def test_a_refit_needs_an_error_network_and_enough_data(data: dict) -> None:
    with pytest.raises(ValueError, match="error network"):
        rf.refit_error(RelaxModel(), [data["recent"]], CFG, seed=0)
    short = rf.RollingBuffer(10.0, 0.02)
    for k in range(100):
        short.append(0.02 * k, np.zeros(8), np.zeros(4))
    with pytest.raises(ValueError, match="holdout_s"):
        rf.split_recent(short.snapshot(), CFG.holdout_s)
    with pytest.raises(ValueError, match="control_dt"):
        rf.RollingBuffer(10.0, 0.03)


def _worse(model: StepModel) -> StepModel:
    worse = copy.deepcopy(model)
    with torch.no_grad():
        last_layer(worse.err).bias[4:8] = 1.0  # a wrong drift of the angles and their rates at every step
    return worse


def test_probation_rolls_back_a_model_that_did_worse_than_the_one_it_replaced(data: dict) -> None:
    """The worker compares the model on probation with the one it replaced on the newest data: the worse one
    on probation is rolled back (the refit starts from, and is gated against, the replaced one); a better one
    stays."""
    good, worse = data["model"], _worse(data["model"])
    rf._worker_init(data["original"], data["original"], CFG, None, FIRST)
    back = rf.run_refit(rf.RefitRequest(2, 10.0, worse, data["recent"], seed=3, previous=good))
    assert back.rollback and back.probation is not None
    assert back.probation["previous"] < 0.95 * back.probation["current"]
    # the candidate was gated against the replaced model: its error on the hold-out is the probation's "previous"
    assert back.decision.current_recent == pytest.approx(back.probation["previous"], rel=1e-9)
    kept = rf.run_refit(rf.RefitRequest(3, 10.0, good, data["recent"], seed=3, previous=worse))
    assert not kept.rollback and kept.probation is not None
    assert kept.decision.current_recent == pytest.approx(kept.probation["current"], rel=1e-9)
    plain = rf.run_refit(rf.RefitRequest(4, 10.0, good, data["recent"], seed=3))
    assert not plain.rollback and plain.probation is None


def test_the_adapter_puts_a_swapped_model_on_probation_and_swaps_a_rolled_back_one_back(data: dict) -> None:
    control = RunControl()
    good, worse = data["model"], _worse(data["model"])
    cfg = CFG.model_copy(update={"probation": True})
    adapter = rf.OnlineAdapter(control, good, worker=None, cfg=cfg, control_dt=0.02)  # type: ignore[arg-type]
    cand = copy.deepcopy(good)

    def answer(n: int, accepted: bool, rollback: bool) -> rf.RefitAnswer:
        dec = rf.GateDecision(accepted, "accepted" if accepted else "rejected", 0.1, 0.2, 0.1, 0.1, 1.0, 0.05)
        return rf.RefitAnswer(n, 5.0, cand, dec, {}, 1, rollback, {"current": 0.3, "previous": 0.1})

    # an accepted candidate: swapped in, and on probation — the next request waits for holdout_s under it
    adapter._next_t = 7.0
    adapter._take(rf.RefitRequest(1, 5.0, good, data["recent"], 1), answer(1, True, False), 6.0, 300)
    assert adapter.model is cand and adapter._previous is good and adapter._next_t == pytest.approx(9.0)
    # its probation failed and the new candidate was rejected: the replaced model is swapped back in
    adapter.model, adapter._previous = worse, None  # (as sending the request with `previous` does)
    adapter._take(rf.RefitRequest(2, 9.0, worse, data["recent"], 2, good), answer(2, False, True), 10.0, 500)
    assert adapter.model is good and adapter._previous is None  # an earlier model back: nothing on probation
    changes = control._take()
    assert [c.model for c in changes] == [cand, good]
    assert changes[1].info["source"] == "rollback" and changes[1].info["rollback"] is True
    refits = [e for e in control.events if e["kind"] == "refit"]
    assert [e["rollback"] for e in refits] == [False, True] and refits[1]["probation"]["previous"] == 0.1
    assert [h["rollback"] for h in adapter.history] == [False, True]
    # off (the default): a swap keeps the cadence and puts nothing on probation
    plain = rf.OnlineAdapter(RunControl(), good, worker=None, cfg=CFG, control_dt=0.02)  # type: ignore[arg-type]
    plain._next_t = 7.0
    plain._take(rf.RefitRequest(1, 5.0, good, data["recent"], 1), answer(1, True, False), 6.0, 300)
    assert plain.model is cand and plain._previous is None and plain._next_t == 7.0


def test_the_adapter_follows_an_operator_s_swap_and_never_swaps_a_refit_of_the_replaced_model_in(
    data: dict,
) -> None:
    """A model swapped in by someone else is taken up from its first row (a ``followed`` event); a candidate that
    was refit from the model it replaced is answered but superseded; the next one, refit from the operator's
    model, is swapped in as usual (and is not mistaken for another swap to follow)."""
    control = RunControl()
    good = data["model"]
    operator, cand = copy.deepcopy(good), copy.deepcopy(good)
    adapter = rf.OnlineAdapter(control, good, worker=None, cfg=CFG, control_dt=0.02)  # type: ignore[arg-type]
    ctrl = control.wrap(NEMPC(good, PLANNER), model=good)
    x, goal = np.zeros(8), REF.goal(0.0, PLANNER.horizon, PLANNER.dt)
    ctrl.step(x, goal)
    adapter.on_row(0.0, x, np.zeros(4))
    assert adapter.followed == [] and control.current_model() == (good, 0, {})
    control.swap_model(operator, label="model 7", source="user", record_id=7)
    ctrl.step(x, goal)  # the swap takes effect at this step …
    adapter.on_row(0.02, x, np.zeros(4))  # … and the adapter takes it up with the step's row
    assert adapter.model is operator and ctrl.planner.model is operator
    assert adapter.followed == [{"t": pytest.approx(0.02), "model_version": 1, "source": "user", "model": "model 7",
                                 "record_id": 7}]  # fmt: skip
    (ev,) = [e for e in control.events if e["kind"] == "followed"]
    assert ev["step"] == 1 and ev["model_version"] == 1 and ev["record_id"] == 7

    def answer(n: int) -> rf.RefitAnswer:
        dec = rf.GateDecision(True, "accepted", 0.1, 0.2, 0.1, 0.1, 1.0, 0.05)
        return rf.RefitAnswer(n, 5.0, cand, dec, {}, 1, False, None)

    adapter._take(rf.RefitRequest(1, 0.0, good, data["recent"], 1), answer(1), 3.0, 150)  # refit from `good`
    assert control._take() == [] and adapter.model is operator  # nothing swapped
    h = adapter.history[-1]
    assert h["superseded"] and not h["decision"]["accepted"] and h["decision"]["gate_accepted"]
    assert h["decision"]["reason"].startswith("superseded: the run's model changed to version 1")
    assert [e["accepted"] for e in control.events if e["kind"] == "refit"] == [False]
    adapter._take(
        rf.RefitRequest(2, 3.0, operator, data["recent"], 2), answer(2), 6.0, 300
    )  # from the operator's
    assert adapter.model is cand and adapter.history[-1]["model_version"] == 2
    ctrl.step(x, goal)
    adapter.on_row(0.04, x, np.zeros(4))
    assert ctrl.planner.model is cand and len(adapter.followed) == 1  # its own swap: nothing more to follow


def test_a_last_layer_refit_moves_only_the_output_layer(data: dict) -> None:
    """``trainable: "last_layer"``: the candidate's N_err differs from the current one in its output layer only
    (N_x, N_u and N_out's hidden layers bit-identical, the normalisation kept); an unknown choice is refused."""
    cfg = CFG.model_copy(update={"trainable": "last_layer"})
    train, _ = rf.split_recent(data["recent"], cfg.holdout_s)
    cand, info = rf.refit_error(data["model"], [train], cfg, seed=3)
    cur_err, new_err = data["model"].err.state_dict(), cand.err.state_dict()
    out = {f"n_out.{len(cand.err.n_out) - 1}.weight", f"n_out.{len(cand.err.n_out) - 1}.bias"}
    assert out <= set(new_err)
    for name, value in new_err.items():
        assert torch.equal(value, cur_err[name]) != (name in out), name
    assert info["epochs"] > 0
    with pytest.raises(ValueError, match="trainable"):
        rf.RefitConfig(trainable="first_layer")


def test_a_partial_step_lands_between_the_current_and_the_refit_weights(data: dict) -> None:
    """``step_size`` s < 1: every trained N_err weight of the candidate is θ_current + s (θ_refit − θ_current) of
    the full refit of the same seed (its buffers untouched); s outside (0, 1] is refused by name."""
    train, _ = rf.split_recent(data["recent"], CFG.holdout_s)
    full, _ = rf.refit_error(data["model"], [train], CFG, seed=3)
    half, _ = rf.refit_error(data["model"], [train], CFG.model_copy(update={"step_size": 0.25}), seed=3)
    cur = dict(data["model"].err.named_parameters())
    refit = dict(full.err.named_parameters())
    moved = 0
    for name, p in half.err.named_parameters():
        want = cur[name].detach() + 0.25 * (refit[name].detach() - cur[name].detach())
        torch.testing.assert_close(p.detach(), want, rtol=1e-5, atol=1e-7)
        moved += int(not torch.equal(p.detach(), cur[name].detach()))
    assert moved > 0  # it did move
    for name, b in half.err.named_buffers():
        assert torch.equal(b, dict(data["model"].err.named_buffers())[name]), name
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="step_size"):
            rf.RefitConfig(step_size=bad)


def test_the_gate_scores_at_its_configured_horizon(data: dict) -> None:
    """``gate_horizon_s`` sets the open-loop horizon of every gate error (recent, original, the first model's);
    a constant wrong drift grows with the horizon, so the short gate sees a smaller error than the 2 s one."""
    cur = data["model"]
    worse = copy.deepcopy(cur)
    with torch.no_grad():
        last_layer(worse.err).bias[4:8] = 1.0
    _, hold = rf.split_recent(data["recent"], CFG.holdout_s)
    short = CFG.model_copy(update={"gate_horizon_s": 0.1})
    dec = rf.gate(worse, cur, [hold], data["original"], short)
    assert dec.candidate_recent == pytest.approx(rf.gate_error(worse, [hold], 0.1))
    assert dec.current_recent == pytest.approx(rf.gate_error(cur, [hold], 0.1))
    assert dec.candidate_original == pytest.approx(rf.gate_error(worse, data["original"], 0.1))
    assert not dec.accepted
    default = rf.gate(worse, cur, [hold], data["original"], CFG)
    assert CFG.gate_horizon_s == rf.GATE_HORIZON_S == 2.0
    assert dec.candidate_recent < default.candidate_recent
    assert rf.first_original_error(cur, data["original"], 0.1) == pytest.approx(
        rf.gate_error(cur, data["original"], 0.1)
    )
    with pytest.raises(ValueError, match="gate_horizon_s"):
        rf.RefitConfig(gate_horizon_s=0.0)


def test_a_settled_swap_waits_for_the_reference_to_hold_still_and_sends_no_request_meanwhile(
    data: dict,
) -> None:
    """``swap_settled_s`` = 1: a candidate accepted as a reference step begins is swapped in at the first row at
    which the reference held still over the last 1 s and holds over the next 0.5 s; no request is sent while it
    waits, and the next one, from the swapped-in model, goes with the swap's row; a reference that never holds
    still gets the swap after ``every_s``, marked unsettled; without the run's reference the option is refused by
    name."""
    good = data["model"]
    cand = copy.deepcopy(good)
    cfg = CFG.model_copy(update={"swap_settled_s": 1.0})
    dec = rf.GateDecision(True, "accepted", 0.1, 0.2, 0.1, 0.1, 1.0, 0.05)

    class Inbox:  # where the worker process would get the requests (it is tested for real above)
        def __init__(self) -> None:
            self.requests: list[tuple[float, rf.RefitRequest]] = []

        def submit(self, req: rf.RefitRequest) -> Future:
            self.requests.append((req.t_request, req))
            return Future()  # never answered here

    def run(ref: StepReference, t_answer: float, until: float) -> tuple[rf.OnlineAdapter, RunControl, list]:
        control = RunControl()
        adapter = rf.OnlineAdapter(control, good, worker=Inbox(), cfg=cfg, control_dt=0.02,  # type: ignore[arg-type]
                                   reference=ref)  # fmt: skip
        swapped_at = []
        for k in range(round(until / 0.02) + 1):
            t = 0.02 * k
            if abs(t - t_answer) < 1e-9:
                adapter._next_t = 0.0  # a request would be due at every row from now on
                adapter._take(rf.RefitRequest(1, t - 1.0, good, data["recent"], 1),
                              rf.RefitAnswer(1, t - 1.0, cand, dec, {}, 1), t, k)  # fmt: skip
                if adapter._deferred is None:
                    break
            elif adapter._deferred is not None or t < t_answer:
                adapter._next_t = adapter._next_t if t >= t_answer else 1e9  # none before the answer
                adapter.on_row(t, np.zeros(8), np.zeros(4))
                if adapter._deferred is None and t > t_answer:
                    swapped_at.append(t)
                    break
        return adapter, control, swapped_at

    steps = StepReference([[0.0, 0.0], [0.3, 0.0], [0.3, 0.4], [0.0, 0.4]], hold_s=2.0)  # steps at 2, 4, 6 s
    adapter, control, swapped_at = run(steps, 4.0, 8.0)
    assert swapped_at == [pytest.approx(5.0)]  # held still over [4, 5.5]; at 4.98 it had moved 0.98 s before
    (change,) = control._take()
    assert change.model is cand and adapter.model is cand
    (h,) = adapter.history
    assert h["t_swap"] == pytest.approx(5.0) and h["deferred_s"] == pytest.approx(1.0) and h["settled"]
    assert adapter.settled(5.0) and not adapter.settled(4.98) and not adapter.settled(5.52)
    inbox = adapter.worker
    assert [t for t, _ in inbox.requests] == [pytest.approx(5.0)]  # type: ignore[attr-defined]
    assert inbox.requests[0][1].model is cand  # type: ignore[attr-defined]
    # answered in a settled moment: swapped in at once
    adapter, control, _ = run(steps, 3.0, 8.0)
    assert adapter.history[0]["deferred_s"] == 0.0 and [c.model for c in control._take()] == [cand]
    # a reference that never holds still for 1.5 s: swapped in after every_s (2 s), unsettled
    fast = StepReference([[0.1 * i, 0.0] for i in range(40)], hold_s=0.5)
    adapter, control, swapped_at = run(fast, 4.0, 9.0)
    assert swapped_at == [pytest.approx(4.0 + cfg.every_s)] and not adapter.history[0]["settled"]
    with pytest.raises(ValueError, match="reference"):
        rf.OnlineAdapter(RunControl(), good, worker=None, cfg=cfg, control_dt=0.02)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="swap_settled_s"):
        rf.RefitConfig(swap_settled_s=0.0)


def test_a_candidate_waiting_for_a_settled_moment_is_superseded_by_an_operator_s_swap(data: dict) -> None:
    good = data["model"]
    operator, cand = copy.deepcopy(good), copy.deepcopy(good)
    control = RunControl()
    ref = StepReference([[0.0, 0.0], [0.3, 0.0]], hold_s=4.0)  # a step at 4 s: not settled before 5 s
    cfg = CFG.model_copy(update={"swap_settled_s": 1.0})
    adapter = rf.OnlineAdapter(control, good, worker=None, cfg=cfg, control_dt=0.02, reference=ref)  # type: ignore[arg-type]
    ctrl = control.wrap(NEMPC(good, PLANNER), model=good)
    x, goal = np.zeros(8), REF.goal(0.0, PLANNER.horizon, PLANNER.dt)
    adapter.on_row(0.0, x, np.zeros(4))
    dec = rf.GateDecision(True, "accepted", 0.1, 0.2, 0.1, 0.1, 1.0, 0.05)
    adapter._take(
        rf.RefitRequest(1, 3.0, good, data["recent"], 1), rf.RefitAnswer(1, 3.0, cand, dec), 4.0, 200
    )
    assert adapter._deferred is not None and control.model_version == 0
    control.swap_model(operator, label="model 7", source="user", record_id=7)
    ctrl.step(x, goal)
    adapter.on_row(4.02, x, np.zeros(4))  # the operator's model runs from this row: the candidate is dropped
    assert adapter._deferred is None and adapter.model is operator
    (h,) = adapter.history
    assert h["superseded"] and not h["decision"]["accepted"] and h["decision"]["gate_accepted"]
    assert "settled moment" in h["decision"]["reason"] and "model_version" not in h


def test_the_recheck_swaps_in_only_a_candidate_that_predicts_the_steps_since_its_request_as_well(
    data: dict,
) -> None:
    """``recheck_bound`` = 1: a gate-accepted candidate is scored again, in the worker, on the steps measured since
    its request (at least gate_horizon_s + 0.5 s of them, waited for where fewer, no request sent meanwhile) and
    swapped in only if its error there is at most the current model's; a worse one is recorded rejected by name."""
    current = data["model"]
    exact = StepModel(
        analytical=RelaxModel(gain=ROBOT_GAIN), err=copy.deepcopy(current.err), freeze_base=True
    )
    worse = StepModel(analytical=RelaxModel(gain=0.001), err=copy.deepcopy(current.err), freeze_base=True)
    cfg = CFG.model_copy(update={"recheck_bound": 1.0})
    rf._worker_init(data["original"], data["original"], cfg, None, FIRST)
    dec = rf.GateDecision(True, "accepted", 0.1, 0.2, 0.1, 0.1, 1.0, 0.05)
    run = data["recent"]  # measured on the drifted robot (ROBOT_GAIN), 50 Hz

    class Worker:  # the worker process's functions, called in this one (the process is tested for real above)
        def __init__(self) -> None:
            self.rechecks: list[rf.RecheckRequest] = []
            self.requests: list[float] = []

        def submit(self, req: rf.RefitRequest) -> Future:
            self.requests.append(req.t_request)
            return Future()  # never answered here

        def submit_recheck(self, req: rf.RecheckRequest) -> Future:
            self.rechecks.append(req)
            fut: Future = Future()
            fut.set_result(rf.run_recheck(req))
            return fut

    def play(
        cand: StepModel, t_request: float, t_answer: float
    ) -> tuple[rf.OnlineAdapter, RunControl, Worker]:
        control, worker = RunControl(), Worker()
        adapter = rf.OnlineAdapter(control, current, worker=worker, cfg=cfg, control_dt=0.02)  # type: ignore[arg-type]
        adapter._next_t = 1e9  # no request of its own before the answer
        for k, t in enumerate(run.t):
            adapter.on_row(float(t), run.x[k], run.u[k])
            if abs(t - t_answer) < 1e-9:
                adapter._next_t = 0.0  # a request would be due at every row from now on
                adapter._take(rf.RefitRequest(1, t_request, current, run, 1),
                              rf.RefitAnswer(1, t_request, cand, dec, {}, 1), float(t), k)  # fmt: skip
            if t > t_answer and adapter._recheck is None:
                break
        return adapter, control, worker

    adapter, control, worker = play(exact, 5.0, 8.0)  # 3 s since the request: checked at once
    (req,) = worker.rechecks
    assert req.candidate is exact and req.current is current
    assert req.fresh.t[0] == pytest.approx(5.0) and len(req.fresh.t) == 151
    (h,) = adapter.history
    assert h["decision"]["accepted"] and h["recheck"]["passed"] and h["recheck"]["bound"] == 1.0
    assert h["recheck"]["candidate"] < 0.5 * h["recheck"]["current"]  # the exact model predicts far better
    assert h["t_answer"] == pytest.approx(8.0) and [c.model for c in control._take()] == [exact]
    (ev,) = [e for e in control.events if e["kind"] == "refit"]
    assert ev["accepted"] and ev["recheck"]["passed"]

    adapter, control, worker = play(worse, 5.0, 8.0)
    (h,) = adapter.history
    assert not h["decision"]["accepted"] and h["decision"]["gate_accepted"]
    assert h["decision"]["reason"].startswith("recheck: error") and not h["recheck"]["passed"]
    assert h["recheck"]["candidate"] > h["recheck"]["current"]
    assert control._take() == [] and adapter.model is current and "model_version" not in h

    adapter, control, worker = play(exact, 5.0, 6.0)  # 1 s since the request: it waits for 2.5 s of data
    (req,) = worker.rechecks
    assert req.fresh.t[-1] == pytest.approx(7.5) and adapter.history[0]["t_answer"] == pytest.approx(7.5)
    # none sent while the candidate waited for its recheck; the next goes with the swap's row
    assert worker.requests == [pytest.approx(7.5)]
    assert [c.model for c in control._take()] == [exact]
    with pytest.raises(ValueError, match="recheck_bound"):
        rf.RefitConfig(recheck_bound=0.0)
