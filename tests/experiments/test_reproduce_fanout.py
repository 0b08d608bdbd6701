"""The reproduce fan-out over seeds × rig instances: the aggregate's numbers by hand, and one real smoke fan-out of
two combinations through the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from app.cli.main import cli
from core.experiments.batch import summarize
from core.experiments.fanout import aggregate_rows, combinations, improvement

runner = CliRunner()


def _row(
    seed: int, sur: tuple[float, float, float], comb: tuple[float, float, float] | None
) -> dict[str, Any]:
    ex = {"rig_surrogate": dict(zip(("mean_error", "median_error", "itae"), sur, strict=True))}
    if comb is not None:
        ex["rig_combined"] = dict(zip(("mean_error", "median_error", "itae"), comb, strict=True))
    return {"seed": seed, "instance_seed": None, "experiments": ex}


def test_aggregate_of_three_combinations_by_hand() -> None:
    rows = [
        _row(0, (2.0, 1.0, 10.0), (1.0, 0.5, 2.0)),
        _row(1, (4.0, 2.0, 20.0), (1.0, 1.0, 5.0)),
        _row(2, (3.0, 3.0, 30.0), (1.5, 1.5, 3.0)),
    ]
    agg = aggregate_rows(rows)
    s = agg["experiments"]["rig_surrogate"]["mean_error"]
    # values 2, 4, 3: mean 3, std 1 (ddof 1); an error is never negative: the seeded bootstrap interval, which at
    # n = 3 spans the values (core.experiments.stats; the t-interval was 3 ∓ 2.484338)
    assert s["n"] == 3 and math.isclose(s["mean"], 3.0) and math.isclose(s["std"], 1.0)
    assert s["ci_method"] == "bootstrap" and s["ci95"] == pytest.approx([2.0, 4.0])
    # improvement of the mean error per combination: 1 − 1/2 = 0.5, 1 − 1/4 = 0.75, 1 − 1.5/3 = 0.5
    # mean 0.583333, std √((2 · 0.083333² + 0.166667²) / 2) = 0.144338, half 4.303 · 0.144338 / √3 = 0.358583
    imp = agg["improvement"]["mean_error"]
    assert imp["n"] == 3
    assert math.isclose(imp["mean"], 0.5833333, rel_tol=1e-6)
    assert math.isclose(imp["std"], 0.1443376, rel_tol=1e-6)
    assert math.isclose(imp["ci95"][1] - imp["mean"], 0.3585834, rel_tol=1e-5)
    # ITAE improvements 0.8, 0.75, 0.9: mean 0.816667
    assert math.isclose(agg["improvement"]["itae"]["mean"], 0.8166667, rel_tol=1e-6)


def test_missing_or_zero_baseline_is_left_out_of_the_improvement() -> None:
    rows = [_row(0, (2.0, 1.0, 4.0), (1.0, 1.0, 1.0)), _row(1, (0.0, 1.0, 4.0), (1.0, 1.0, 1.0)),
            _row(2, (2.0, 1.0, 4.0), None)]  # fmt: skip
    assert math.isnan(improvement(rows[1], "mean_error")) and math.isnan(improvement(rows[2], "itae"))
    agg = aggregate_rows(rows)
    imp = agg["improvement"]["mean_error"]
    assert imp["n"] == 1 and imp["mean"] == 0.5 and math.isnan(imp["std"])
    assert agg["experiments"]["rig_combined"]["itae"]["n"] == 2
    assert agg["experiments"]["rig_surrogate"]["mean_error"] == summarize([2.0, 0.0, 2.0])


def test_combinations_are_the_grid_and_refuse_repeats() -> None:
    combos = combinations([0, 1], [None, 3])
    assert [c.name for c in combos] == [
        "seed-0_instance-default", "seed-0_instance-3", "seed-1_instance-default", "seed-1_instance-3",
    ]  # fmt: skip
    with pytest.raises(ValueError, match="seeds"):
        combinations([1, 1])
    with pytest.raises(ValueError, match="instances"):
        combinations([1], [])


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--seeds", "0,x"], "--seeds"),
        (["--seeds", "0,0"], "--seeds"),
        (["--instances", "-1"], "--instances"),
        (["--seeds", "0", "--executor", "moon"], "--executor"),
        (["--instances", "1", "--rig", '{"plant": "analytical"}'], "--instances"),
    ],
)
def test_bad_fanout_input_exits_2_naming_the_option(args: list[str], field: str, tmp_path: Path) -> None:
    result = runner.invoke(cli, ["reproduce", "--out", str(tmp_path / "o"), *args])
    assert result.exit_code == 2, result.output
    assert field in result.output and len(result.output.strip().splitlines()) == 1


@pytest.mark.slow
def test_smoke_fanout_of_two_rig_instances_writes_each_run_and_the_aggregate(tmp_path: Path) -> None:
    out = tmp_path / "fan"
    args = ["reproduce", "--preset", "smoke", "--seeds", "0", "--instances", "0,3", "--out", str(out),
            "--no-figures", "--only", "rig_surrogate,rig_combined", "--executor", "local",
            "--data-dir", str(tmp_path / "var")]  # fmt: skip
    result = runner.invoke(cli, args)
    assert result.exit_code == 0, result.output
    agg = json.loads((out / "aggregate.json").read_text())
    assert agg["n"] == 2 and [c["dir"] for c in agg["combinations"]] == [
        "seed-0_instance-0",
        "seed-0_instance-3",
    ]
    runs = [
        json.loads((out / d / "results.json").read_text()) for d in ("seed-0_instance-0", "seed-0_instance-3")
    ]
    assert [r["rig"].get("instance_seed") for r in runs] == [0, 3] and all(r["seed"] == 0 for r in runs)
    assert set(agg["experiments"]) == {"rig_surrogate", "rig_combined"}
    for name in ("rig_surrogate", "rig_combined"):
        for stat in ("mean_error", "median_error", "itae"):
            vals = [r["experiments"][name][stat] for r in runs]
            s = agg["experiments"][name][stat]
            assert s["n"] == 2 and math.isclose(s["mean"], sum(vals) / 2, rel_tol=1e-12)
            assert s["ci95"] == [None, None] and "n < 3" in s["ci_note"]  # two runs: no interval
    for stat in ("mean_error", "median_error", "itae"):
        per_run = [r["improvement"][stat] for r in runs]  # reproduce's own 1 − combined/surrogate
        assert math.isclose(agg["improvement"][stat]["mean"], sum(per_run) / 2, rel_tol=1e-9, abs_tol=1e-12)
    md = (out / "aggregate.md").read_text()
    assert "| rig_combined | itae | 2 |" in md and "Improvement of rig_combined over rig_surrogate" in md
    printed = json.loads(result.stdout.strip().splitlines()[-1])
    assert printed["n"] == 2 and printed["improvement"] == agg["improvement"]
