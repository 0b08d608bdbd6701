"""``reproduce --adapt`` (core/experiments/adapt.py): the after-drift errors, each swap's next second against the
frozen run, the report, the documented profile, and the CLI's refusals."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from app.cli.main import cli
from core.experiments.adapt import (
    DEFAULT_DRIFT,
    DEFAULT_REFIT,
    DEFAULT_STEPS,
    _summary,
    adapt_markdown,
    adapt_refit,
    after_drift_errors,
    base_rate,
    drift_stretches,
)
from core.experiments.references import RandomStepsSpec, make_reference
from core.experiments.runner import ExperimentResult
from core.plants.rig.drift import DriftConfig

DRIFT = DriftConfig(stiffness={"start_s": 2.0, "duration_s": 2.0, "scale": 1.5})


def _result(err: np.ndarray, events: list | None = None) -> ExperimentResult:
    """A run whose tracking error is ``err`` (N,) rad on u, at 50 Hz."""
    n = len(err)
    x = np.zeros((n, 8))
    x[:, 6] = err
    return ExperimentResult(
        t=np.arange(n) * 0.02, ref=np.zeros((n, 2)), x_meas=x, x_true=x, u=np.zeros((n, 4)), cost=np.zeros(n),
        plan=np.zeros((n, 2, 2)), step_time_s=np.zeros(n), deadline_miss=np.zeros(n, bool), segments=np.zeros(1),
        meta={"events": events or []},
    )  # fmt: skip


def test_the_errors_before_during_and_after_the_drift() -> None:
    t = np.arange(400) * 0.02
    err = np.where(t < 2.0, 0.1, np.where(t < 4.0, 0.2, 0.3))
    out = after_drift_errors(_result(err), DRIFT)
    assert out == pytest.approx(
        {"mean_error_before_drift": 0.1, "mean_error_during_drift": 0.2, "mean_error_after_drift": 0.3}
    )


def test_the_summary_compares_each_swap_s_next_second_with_the_frozen_run() -> None:
    n = 400
    frozen = _result(np.full(n, 0.4))
    offline = _result(np.full(n, 0.2))
    err = np.full(n, 0.4)
    err[250:] = 0.22  # the swap at 5 s helps from then on
    swap = {"kind": "model", "step": 250, "t": 5.0, "candidate": 2, "model_version": 1}
    gate = {"kind": "refit", "step": 240, "t": 4.8, "accepted": True}
    adaptive = _result(err, [gate, swap])
    results = {"frozen": frozen, "adaptive": adaptive, "offline": offline}
    metrics = {r: {"mean_error_after_drift": after_drift_errors(v, DRIFT)["mean_error_after_drift"]}
               for r, v in results.items()}  # fmt: skip
    log = [{"number": 1, "decision": {"accepted": False}}, {"number": 2, "decision": {"accepted": True}}]
    s = _summary(results, metrics, log, DRIFT, DEFAULT_REFIT)
    (sw,) = s["swaps"]
    assert sw["t"] == 5.0 and sw["next_second_adaptive"] == pytest.approx(0.22)
    assert sw["next_second_ratio"] == pytest.approx(0.55)
    assert s["candidates"] == 2 and s["accepted"] == 1
    assert s["adaptive_vs_frozen_reduction"] == pytest.approx(
        1 - metrics["adaptive"]["mean_error_after_drift"] / 0.4
    )
    assert s["adaptive_vs_offline"] == pytest.approx(metrics["adaptive"]["mean_error_after_drift"] / 0.2)


def test_the_summary_joins_each_swap_with_its_branches_from_the_same_state() -> None:
    """The paired reading: the swap's next second against the branch with the frozen model and with the model it
    replaced, both from the swap's own state; and the check that the swap branch repeated the run."""
    n = 400
    err = np.full(n, 0.4)
    err[250:300] = 0.3
    swap = {"kind": "model", "step": 250, "t": 5.0, "candidate": 2, "model_version": 1}
    results = {"frozen": _result(np.full(n, 0.2)), "adaptive": _result(err, [swap]),
               "offline": _result(np.full(n, 0.2))}  # fmt: skip
    metrics = {r: {"mean_error_after_drift": 0.3} for r in results}
    forks = [{"step": 250, "t": 5.0, "model_version": 1, "swap": 0.3, "kept": 0.25, "frozen": 0.32},
             {"step": 99, "t": 1.98, "model_version": 9, "swap": 1.0, "kept": 1.0, "frozen": 1.0}]  # fmt: skip
    s = _summary(results, metrics, [], DRIFT, DEFAULT_REFIT, forks)
    (sw,) = s["swaps"]
    assert sw["next_second_ratio"] == pytest.approx(1.5)  # against the frozen *run*: 0.3 / 0.2
    assert sw["paired"] == {"swap": 0.3, "kept": 0.25, "frozen": 0.32}
    assert sw["paired_ratio"] == pytest.approx(0.3 / 0.32) and sw["paired_vs_kept"] == pytest.approx(1.2)
    assert sw["paired_check"] == pytest.approx(0.0, abs=1e-12)
    assert s["worst_paired_ratio"] == pytest.approx(0.3 / 0.32) and s[
        "worst_paired_vs_kept"
    ] == pytest.approx(1.2)
    assert np.isnan(_summary(results, metrics, [], DRIFT, DEFAULT_REFIT)["worst_paired_ratio"])  # no branches
    assert "paired" not in _summary(results, metrics, [], DRIFT, DEFAULT_REFIT)["swaps"][0]


def test_the_summary_reads_the_spread_the_offline_branch_and_the_expected_next_second() -> None:
    """Per swap: the frozen model's own spread (other planner draws), the offline model's second, and the mean
    over planner draws of each model; the counts over the margin (5 %)."""
    n = 400
    swaps = [{"kind": "model", "step": 250, "t": 5.0, "candidate": 2, "model_version": 1},
             {"kind": "model", "step": 300, "t": 6.0, "candidate": 3, "model_version": 2}]  # fmt: skip
    results = {"frozen": _result(np.full(n, 0.2)), "adaptive": _result(np.full(n, 0.3), swaps),
               "offline": _result(np.full(n, 0.2))}  # fmt: skip
    metrics = {r: {"mean_error_after_drift": 0.3} for r in results}
    forks = [{"step": 250, "t": 5.0, "model_version": 1, "swap": 0.3, "kept": 0.3, "frozen": 0.2,
              "frozen_reseeded": 0.22, "offline": 0.1, "swap_draws": [0.3, 0.1, 0.1, 0.1],
              "frozen_draws": [0.2, 0.22, 0.2, 0.18]},
             {"step": 300, "t": 6.0, "model_version": 2, "swap": 0.3, "kept": 0.3, "frozen": 0.3,
              "frozen_reseeded": 0.3, "offline": 0.4, "swap_draws": [0.3, 0.4, 0.4, 0.5],
              "frozen_draws": [0.3, 0.3, 0.3, 0.3]}]  # fmt: skip
    forks[0].update(long_s=2.0, swap_draws_long=[0.2] * 4, frozen_draws_long=[0.25] * 4)  # better over 2 s
    forks[1].update(long_s=2.0, swap_draws_long=[0.33] * 4, frozen_draws_long=[0.3] * 4)  # 10 % worse
    s = _summary(results, metrics, [], DRIFT, DEFAULT_REFIT, forks)
    a, b = s["swaps"]
    assert a["paired_ratio"] == pytest.approx(1.5) and a["paired_spread"] == pytest.approx(1.1)
    assert a["paired_offline_ratio"] == pytest.approx(0.5)
    assert a["paired_mean_ratio"] == pytest.approx(
        0.15 / 0.2
    )  # worse in the run's own draw, better in expectation
    assert a["paired_draws"] == {"swap": [0.3, 0.1, 0.1, 0.1], "frozen": [0.2, 0.22, 0.2, 0.18]}
    assert b["paired_mean_ratio"] == pytest.approx(0.4 / 0.3) and b["paired_offline_ratio"] == pytest.approx(
        4 / 3
    )
    assert (s["paired_over_margin"], s["paired_spread_over_margin"], s["paired_offline_over_margin"]) == (
        1,
        1,
        1,
    )
    assert s["paired_mean_over_margin"] == 1 and s["worst_paired_mean_ratio"] == pytest.approx(4 / 3)
    assert a["paired_mean_ratio_long"] == pytest.approx(0.8) and b["paired_mean_ratio_long"] == pytest.approx(
        1.1
    )
    assert s["worst_paired_mean_ratio_long"] == pytest.approx(1.1) and s["paired_mean_over_margin_long"] == 1
    dec = {"accepted": True, "candidate_recent": 0.05, "current_recent": 0.08, "candidate_original": 0.1,
           "original_bound": 0.3}  # fmt: skip
    refits = [{"number": c, "t_request": 4.0, "t_answer": 5.0, "decision": dec} for c in (2, 3)]
    md = adapt_markdown({**_report(), **s, "refits": refits})
    assert "In expectation over 4 planner draws" in md and "**1.33**; swaps over the margin: 1 of 2" in md
    assert "over the next 2 s" in md and "worst **1.10**; swaps over the margin: 1 of 2" in md
    assert "deferred to a settled moment" not in md  # swapped in when answered: nothing deferred
    log = [{"number": 2, "t_answer": 4.0, "t_swap": 5.0, "deferred_s": 1.0, "settled": True, "decision": dec},
           {"number": 3, "t_answer": 6.0, "t_swap": 6.0, "deferred_s": 0.0, "settled": True, "decision": dec}]  # fmt: skip
    s2 = _summary(results, metrics, log, DRIFT, DEFAULT_REFIT, forks)
    assert [d["deferred_s"] for d in s2["deferred"]] == [1.0, 0.0] and s2["accepted"] == 2
    md2 = adapt_markdown({**_report(), **s2, "refits": refits, "refit": {"swap_settled_s": 1.0}})
    assert (
        "settled moment of the reference (`swap_settled_s` 1.0): 1 of 2, by 1.00 s at most; 0 swapped in"
        in md2
    )
    assert (
        "0.3000 / 0.3000 / 0.2000 / 0.2200 / 0.1000" in md
    )  # swapped in / replaced / frozen / reseeded / offline


def test_the_paired_branches_pair_their_planner_draws() -> None:
    """From a real fork: the swap branch repeats the run, each model's draws are listed the run's own first, and
    the draws are seeded alike for both models — with the swapped-in model as the 'frozen' one, both lists are
    the same seconds."""
    from core.experiments.adapt import paired_next_second
    from core.experiments.control import ForkPoint, RunControl
    from tests.experiments.conftest import RelaxModel
    from tests.experiments.test_control import TriggerPlant, _run

    other = RelaxModel(gain=0.006)
    control = RunControl()
    points: list[ForkPoint] = []
    control.add_fork_sink(points.append)
    res, _ = _run(control, TriggerPlant({12: lambda: control.swap_model(other, label="model 2")}))
    (pt,) = points
    own = float(np.linalg.norm(res.ref[12:22] - res.q[12:22], axis=1).mean())
    out = paired_next_second(pt, RelaxModel(), seconds=0.2, draws=3)
    assert (
        out["swap"] == pytest.approx(own, abs=1e-12)
        and len(out["swap_draws"]) == len(out["frozen_draws"]) == 3
    )
    assert out["swap_draws"][0] == out["swap"] and out["frozen_draws"][:2] == [
        out["frozen"],
        out["frozen_reseeded"],
    ]
    assert len(set(out["swap_draws"])) == 3  # other draws, other seconds
    same = paired_next_second(pt, other, seconds=0.2, draws=3)
    assert same["swap_draws"] == same["frozen_draws"] and "offline" not in same
    single = paired_next_second(pt, other, seconds=0.2, draws=1)
    assert "swap_draws" not in single and single["swap"] == same["swap"]
    # the longer window: the same branches run on; their first 0.2 s are the figures of a 0.2 s branch
    longer = paired_next_second(pt, RelaxModel(), seconds=0.2, draws=3, long_s=0.3)
    own_long = float(np.linalg.norm(res.ref[12:27] - res.q[12:27], axis=1).mean())
    assert longer["long_s"] == 0.3 and longer["swap_draws_long"][0] == pytest.approx(own_long, abs=1e-12)
    assert longer["swap_draws"] == out["swap_draws"] and longer["frozen_draws"] == out["frozen_draws"]
    assert longer["swap_draws_long"] != longer["swap_draws"] and len(longer["frozen_draws_long"]) == 3
    short = paired_next_second(pt, RelaxModel(), seconds=0.2, draws=3, long_s=0.0)
    assert short["swap_draws_long"] == short["swap_draws"] and short["long_s"] == 0.2


def test_the_chance_level_counts_every_window_after_the_drift() -> None:
    """Every 0.25 s a 1 s window from the drift's end (4 s) on; a window is over the margin when the run's mean
    error in it exceeds (1 + margin) × the frozen run's."""
    t = np.arange(1000) * 0.02  # 0 … 19.98 s
    frozen = _result(np.full(1000, 0.2))
    adaptive = _result(np.where((t >= 10.0) & (t < 11.0), 0.3, 0.1))  # one bad second, 1.5 ×
    offline = _result(np.full(1000, 0.205))  # 2.5 % worse everywhere: under a 5 % margin
    br = base_rate({"frozen": frozen, "adaptive": adaptive, "offline": offline}, 4.0, 0.05)
    assert br["adaptive"]["windows"] == br["offline"]["windows"] == len(np.arange(4.0, 18.98 + 1e-9, 0.25))
    # windows overlapping [10, 11) by more than ~1/4 of a second: starts 9.25 … 10.75
    ratios = [(0.1 * (1 - f) + 0.3 * f) / 0.2 for f in
              [max(0.0, min(s0 + 1, 11) - max(s0, 10)) for s0 in np.arange(4.0, 18.98 + 1e-9, 0.25)]]  # fmt: skip
    assert br["adaptive"]["fraction"] == pytest.approx(np.mean(np.array(ratios) > 1.05 + 1e-9), abs=1e-9)
    assert br["adaptive"]["worst"] == pytest.approx(1.5)
    assert br["offline"]["fraction"] == 0.0 and br["offline"]["worst"] == pytest.approx(1.025)


def test_the_stretches_after_the_drift_and_its_two_halves() -> None:
    """12 s stretches from the drift's end (4 s) to the runs' end (t < 40 s), and the two halves of that time:
    each run's own mean per stretch (its error set per stretch here), the last stretch cut at the end."""
    t = np.arange(2000) * 0.02  # 0 … 39.98 s
    err = np.select([t < 4.0, t < 16.0, t < 28.0], [9.0, 0.3, 0.2], 0.1)
    results = {"frozen": _result(np.full(2000, 0.4)), "adaptive": _result(err), "offline": _result(err / 2)}
    st = drift_stretches(results, DRIFT.end_s())
    assert st["edges"][:3] == [4.0, 16.0, 28.0] and st["edges"][-1] == pytest.approx(39.98, abs=1e-6)
    assert st["adaptive"] == pytest.approx([0.3, 0.2, 0.1]) and st["frozen"] == pytest.approx([0.4] * 3)
    assert st["half_s"] == pytest.approx(4.0 + (39.98 - 4.0) / 2)
    second = err[t >= st["half_s"]].mean()
    assert st["second_half"]["adaptive"] == pytest.approx(second)
    assert st["second_half"]["offline"] == pytest.approx(second / 2)
    assert st["first_half"]["adaptive"] == pytest.approx(err[(t >= 4.0) & (t < st["half_s"])].mean())
    metrics = {r: {"mean_error_after_drift": after_drift_errors(v, DRIFT)["mean_error_after_drift"]}
               for r, v in results.items()}  # fmt: skip
    s = _summary(results, metrics, [], DRIFT, DEFAULT_REFIT)
    assert s["second_half_adaptive_vs_offline"] == pytest.approx(2.0)
    assert s["second_half_adaptive_vs_frozen_reduction"] == pytest.approx(1 - second / 0.4)


def _report() -> dict:  # type: ignore[type-arg]
    m = {k: 0.1 for k in ("itae", "mean_error", "median_error", "std_error", "mean_error_before_drift",
                          "mean_error_during_drift", "mean_error_after_drift")}  # fmt: skip
    return {"preset": "quick", "seed": 0, "rig": {"plant": "rig"}, "drift": DRIFT.model_dump(mode="json"),
            "drift_starts": DRIFT.resolved_starts(), "drift_end_s": DRIFT.end_s(),
            "experiments": {"frozen": m, "adaptive": m, "offline": m}, "refits": []}  # fmt: skip


def test_the_report_lists_every_candidate_and_the_swap() -> None:
    m = {k: 0.1 for k in ("itae", "mean_error", "median_error", "std_error", "mean_error_before_drift",
                          "mean_error_during_drift", "mean_error_after_drift")}  # fmt: skip
    dec = {"accepted": True, "candidate_recent": 0.05, "current_recent": 0.08, "candidate_original": 0.1,
           "original_bound": 0.3}  # fmt: skip
    r = {"preset": "quick", "seed": 0, "rig": {"plant": "rig"}, "drift": DRIFT.model_dump(mode="json"),
         "drift_starts": DRIFT.resolved_starts(), "drift_end_s": DRIFT.end_s(),
         "experiments": {"frozen": m, "adaptive": m, "offline": m}, "adaptive_vs_offline": 1.0,
         "adaptive_vs_frozen_reduction": 0.0, "candidates": 1, "accepted": 1, "worst_next_second_ratio": 0.9,
         "refits": [{"number": 1, "t_request": 10.0, "t_answer": 13.0, "decision": dec}],
         "swaps": [{"candidate": 1, "t": 13.02, "next_second_adaptive": 0.1, "next_second_frozen": 0.2}]}  # fmt: skip
    md = adapt_markdown(r)
    assert (
        "| 1 | 10.0 | 13.0 | 0.0500 / 0.0800 | 0.1000 (0.3000) | accepted | 13.02 | 0.1000 / 0.2000 |" in md
    )
    assert "per stretch" not in md  # an older result without stretches: no such table
    r["stretches"] = {"edges": [4.0, 16.0, 20.0], "half_s": 12.0, "frozen": [0.4, 0.4], "adaptive": [0.3, 0.2],
                      "offline": [0.2, 0.1], "first_half": {"frozen": 0.4, "adaptive": 0.3, "offline": 0.2},
                      "second_half": {"frozen": 0.4, "adaptive": 0.25, "offline": 0.15}}  # fmt: skip
    r["second_half_adaptive_vs_offline"], r["second_half_adaptive_vs_frozen_reduction"] = 0.25 / 0.15, 0.375
    md = adapt_markdown(r)
    assert "second half (t ≥ 12 s): adaptive / offline = 1.67, adaptive vs frozen 38 % lower" in md
    assert "| model | 4–16 s | 16–20 s | first half | second half |" in md
    assert "| adaptive | 0.300 | 0.200 | 0.300 | 0.250 |" in md
    assert "refit online" in md and "retrained offline" in md
    assert "recent 2 s error" in md  # the gate's horizon: the default (an older result records no refit)
    r["refit"] = {"gate_horizon_s": 0.1}
    assert "recent 0.1 s error: candidate / current" in adapt_markdown(r)
    assert "Real time" not in adapt_markdown(r)  # simulated time (and older results): no timing lines
    rt = {"completed_fraction": 1.0, "deadline_misses": 0.0, "ticks_skipped": 2.0, "plan_age_median_ms": 20.0,
          "plan_age_p99_ms": 41.0, "plan_age_max_ms": 52.5, "safety_stop": None}  # fmt: skip
    stop = {"kind": "plan_stale", "reason": "newest plan is 224 ms old (bound 100 ms); input held"}
    r.update(mode="realtime", loop={"planning": "async"},
             experiments={"frozen": {**m, **rt}, "adaptive": {**m, **rt, "completed_fraction": 0.64,
                                                              "safety_stop": stop}, "offline": {**m, **rt}})  # fmt: skip
    md = adapt_markdown(r)
    assert "Real time (the rig on the wall clock, planning async" in md
    assert "- frozen: ran 100 % of the reference, deadline misses 0, ticks skipped 2, plan age median / p99 / max " \
           "20.0 / 41.0 / 52.5 ms" in md  # fmt: skip
    assert "- adaptive: ran 64 % of the reference, **stopped early**: newest plan is 224 ms old" in md


def test_the_documented_profile_fits_its_reference() -> None:
    length = make_reference(RandomStepsSpec(**DEFAULT_STEPS, seed=0)).duration
    assert DEFAULT_DRIFT.end_s() == 12.0 and length == 120.0
    assert DEFAULT_REFIT.min_data_s < DEFAULT_DRIFT.end_s() < length - 2 * DEFAULT_REFIT.every_s
    settled = DEFAULT_DRIFT.settled()
    assert settled.end_s() == 0.0 and settled.stiffness is not None and settled.stiffness.scale == 1.6


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["reproduce", "--adapt", "--drift", '{"stiffness": {"scale": 99}}'], "--drift"),
        (["reproduce", "--adapt", "--refit", '{"margin": 2}'], "--refit"),
        (["reproduce", "--adapt", "--refit", '{"window_s": 8}'], "min_data_s"),  # over DEFAULT_REFIT's 10 s
        (["reproduce", "--adapt", "--refit", "[1]"], "--refit"),
        (["reproduce", "--adapt", "--steps", '{"n": 0}'], "--steps"),
        (["reproduce", "--adapt", "--steps", '{"n": 4, "seed": 3}'], "--steps"),
        (["reproduce", "--adapt", "--steps", "[4]"], "--steps"),
        (["reproduce", "--adapt", "--preset", "huge"], "--preset"),
        (["reproduce", "--adapt", "--rig", "[1]"], "--rig"),
        (["reproduce", "--adapt", "--rig", '{"plant": "analytical"}'], "rig"),
        # flags of Table 2's reproduce that --adapt would not honour: refused, never silently ignored
        (["reproduce", "--adapt", "--only", "rig_combined"], "--only"),
        (["reproduce", "--adapt", "--seeds", "0,1"], "--seeds"),
        (["reproduce", "--adapt", "--instances", "0,3"], "--instances"),
        (["reproduce", "--adapt", "--planners", "nempc,mppi"], "--planners"),
        (["reproduce", "--adapt", "--error-history", "3"], "--error-history"),
        (["reproduce", "--adapt", "--no-hybrid"], "--hybrid"),
        (["reproduce", "--adapt", "--precision", "bfloat16"], "--precision"),
        (["reproduce", "--adapt", "--planning", "async"], "--planning"),  # async needs --mode realtime
        (["reproduce", "--adapt", "--mode", "fast"], "--mode"),
        (["reproduce", "--adapt", "--mode", "realtime", "--refit", '{"latency_s": 3}'], "latency_s"),
        (["reproduce", "--adapt", "--mode", "realtime", "--max-plan-age-s", "0.5"], "--max-plan-age-s"),
    ],
)
def test_bad_adapt_input_exits_2_with_one_line(args: list[str], field: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    result = CliRunner().invoke(cli, [*args, "--out", str(tmp_path / "o")])
    assert result.exit_code == 2, result.output
    assert field in result.output and len(result.output.strip().splitlines()) == 1


def test_refit_fields_go_over_the_documented_refit_in_core_the_cli_and_the_pipeline_schema() -> None:
    """``{"swap_settled_s": 1}`` is DEFAULT_REFIT with settled swaps: in core, and in the pipeline's
    ``adapt.refit``. DEFAULT_REFIT is RefitConfig's defaults (one default refit everywhere:
    the experiment's ``adapt`` too)."""
    from pydantic import ValidationError

    from app.api.schemas.pipelines import PipelineAdapt
    from core.learning.refit import RefitConfig

    want = DEFAULT_REFIT.model_copy(update={"swap_settled_s": 1.0})
    assert (
        RefitConfig() == DEFAULT_REFIT
        and DEFAULT_REFIT.step_size == 0.5
        and DEFAULT_REFIT.window_s == 25.0
        and DEFAULT_REFIT.recheck_bound == 1.0
    )
    assert adapt_refit({"swap_settled_s": 1.0}) == want
    assert adapt_refit(None) is DEFAULT_REFIT and adapt_refit({}) == DEFAULT_REFIT
    own = RefitConfig(margin=0.1)
    assert adapt_refit(own) is own  # a typed config is taken as it is
    schema = PipelineAdapt.model_validate({"refit": {"swap_settled_s": 1.0}})
    assert schema.refit == want and schema.kwargs()["refit"] == want.model_dump(mode="json")
    assert PipelineAdapt.model_validate({}).refit is None  # left out: adapt() takes DEFAULT_REFIT
    with pytest.raises(ValidationError, match="min_data_s"):  # conflicts with a default: named
        PipelineAdapt.model_validate({"refit": {"window_s": 8.0}})
    with pytest.raises(ValidationError, match="margin"):
        adapt_refit({"margin": 2})


def test_the_steps_help_gives_the_documented_reference() -> None:
    import json

    out = CliRunner().invoke(cli, ["reproduce", "--help"], env={"COLUMNS": "400"}).output
    assert json.dumps(DEFAULT_STEPS).replace(" ", "") in out.replace(" ", "").replace("│", "")


def test_the_adaptation_experiment_in_real_time(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """``adapt(mode="realtime")``: the three runs one after another on the wall clock, the refit's answers taken on
    arrival (latency_s recorded as None), no paired branches, and the real-time figures in adapt.json and adapt.md
    (smoke sizes: three 8 s runs, synchronous planning, so a loaded machine misses deadlines but never stops)."""
    import json

    from core.experiments.adapt import adapt

    refit = {"window_s": 4.0, "holdout_s": 2.5, "min_data_s": 3.0, "every_s": 1.5,
             "stages": [{"horizon": 5, "epochs": 1}], "windows_per_epoch": 64, "margin": 0.0,
             "original_bound": 100.0}  # fmt: skip
    drift = {"stiffness": {"start_s": 0.5, "duration_s": 0.0, "scale": 2.0}}
    r = adapt("smoke", tmp_path, 0, drift=drift, refit=refit, steps={"n": 4, "hold_s": 2.0}, mode="realtime")
    assert r["mode"] == "realtime" and r["loop"]["planning"] == "sync" and r["loop"]["plant_process"] is True
    assert r["refit"]["latency_s"] is None and r["refit"]["window_s"] == 4.0
    assert json.loads((tmp_path / "adapt.json").read_text())["refit"]["latency_s"] is None
    for role in ("frozen", "adaptive", "offline"):
        m = r["experiments"][role]
        assert m["safety_stop"] is None and m["completed_fraction"] == pytest.approx(1.0, abs=0.01)
        assert "deadline_misses" in m and "latency_p99_ms" in m
    assert r["candidates"] >= 1 and all(h["t_answer"] > h["t_request"] for h in r["refits"])
    assert all("paired" not in s for s in r["swaps"])  # no fork in real time
    assert "Real time (the rig on the wall clock, planning sync" in (tmp_path / "adapt.md").read_text()
    with pytest.raises(ValueError, match="planning"):
        adapt("smoke", tmp_path / "x", 0, planning="async")  # async planning needs real time


def test_the_pipeline_runs_the_adaptation_experiment_in_real_time_with_its_runs_in_order() -> None:
    """A pipeline's ``adapt`` with ``mode: realtime`` is accepted (latency_s left out: taken on arrival), and its
    stages list the three runs one after another, as core announces them (``RUN_SPANS``)."""
    from app.api.schemas.pipelines import PipelineCreate
    from app.jobs.kinds.pipeline import plan_adapt_stages
    from core.experiments.adapt import RUN_SPANS

    body = PipelineCreate.model_validate({"preset": "smoke", "mode": "realtime", "planning": "async",
                                          "adapt": {"refit": {"every_s": 4.0}}})  # fmt: skip
    assert body.adapt is not None and body.adapt.refit is not None and body.adapt.refit.every_s == 4.0
    for mode, parallel in (("realtime", False), ("simulated", True)):
        runs = [s for s in plan_adapt_stages({"mode": mode}) if s.key.startswith("experiment ")]
        assert [s.key for s in runs] == [f"experiment {r}" for r in RUN_SPANS[parallel]]
        assert [(s.lo, s.hi) for s in runs] == list(RUN_SPANS[parallel].values())
    assert [r for r in RUN_SPANS[False]] == ["frozen", "adaptive", "offline"]
