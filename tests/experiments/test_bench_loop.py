"""``bench_async_loop``: the asynchronous loop's actuation timing, measured at the plant's boundary."""

from __future__ import annotations

import math

import pytest

from core.experiments.bench_loop import bench_async_loop
from tests.experiments.conftest import RelaxModel, RelaxPlant


def test_the_loop_bench_accounts_for_every_tick_and_reports_the_timing_figures() -> None:
    out = bench_async_loop(
        RelaxModel(),
        {"planner": "nempc", "population": 16, "horizon": 4, "control_dt": 0.02, "seed": 1},
        seconds=1.0,
        plant=RelaxPlant(),
        max_plan_age_s=5.0,  # a loaded machine: the bench reports the age, the test does not bound it
    )
    assert out["safety_stop"] is None
    assert out["rows"] + out["ticks_skipped"] == out["control_ticks"]
    assert out["rows"] >= 1 and out["control_dt_s"] == 0.02 and out["planner"] == "nempc"
    for key in ("jitter_p99_ms", "plan_age_p99_ms", "latency_median_ms", "generations_per_s", "mean_error"):
        assert out[key] is not None and math.isfinite(out[key]) and out[key] >= 0, key
    assert out["plan_age_p99_periods"] == pytest.approx(out["plan_age_p99_ms"] / 20.0)
    assert out["latency_median_ms"] >= out["generation_median_ms"] * 0.999  # latency includes the compute


def test_the_loop_bench_refuses_an_unbounded_duration_and_an_unknown_plant() -> None:
    with pytest.raises(ValueError, match="seconds"):
        bench_async_loop(RelaxModel(), {"planner": "nempc", "population": 16}, seconds=1e9)
    with pytest.raises(ValueError, match="plant"):
        bench_async_loop(RelaxModel(), {"planner": "nempc", "population": 16}, seconds=1.0, plant="robot")


def test_bench_loop_on_the_command_line_prints_its_figures_and_refuses_bad_options() -> None:
    import json

    from typer.testing import CliRunner

    from app.cli.main import cli

    runner = CliRunner()
    for args, field in (
        (["--seconds", "0"], "--seconds"),
        (["--planner", "lqr"], "--planner"),
        (["--rate-hz", "0"], "--rate-hz"),
        (["--model", "analytical"], "--model"),
        (["--max-plan-age-s", "-1"], "--max-plan-age-s"),
        (["--plant", "robot"], "--plant"),
    ):
        res = runner.invoke(cli, ["bench", "loop", *args])
        assert res.exit_code == 2 and field in res.output, res.output
    res = runner.invoke(
        cli, ["bench", "loop", "--seconds", "1", "--rollouts", "32", "--rate-hz", "20", "--json"]
    )
    assert res.exit_code in (0, 1), res.output
    if (
        res.exit_code == 0
    ):  # 1: a machine so loaded that no plan was fresh within the warm-up (said in one line)
        out = json.loads(res.output.strip().splitlines()[-1])
        assert out["control_dt_s"] == 0.05 and out["rows"] + out["ticks_skipped"] == out["control_ticks"]
        assert out["plant"] == "rig" and out["plant_slip_s"] is not None and out["plant_slip_s"] >= 0
    else:
        assert res.output.count("\n") <= 1 and "error:" in res.output
