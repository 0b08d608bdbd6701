"""The control CLI: experiment, reproduce and bench nempc — output contracts and exit code 2 on bad input."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from app.cli.main import cli

runner = CliRunner()


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["bench", "nempc", "--dtype", "float16"], "--dtype"),
        (["bench", "nempc", "--model", "gpt"], "--model"),
        (["bench", "nempc", "--population", "2"], "--population"),
        (["reproduce", "--preset", "huge"], "--preset"),
        (["reproduce", "--rig", "[1, 2]"], "--rig"),
        (["reproduce", "--max-plan-age-s", "0.2"], "--max-plan-age-s"),  # simulated time: no plan ages
        (
            ["reproduce", "--mode", "realtime", "--planning", "async", "--max-plan-age-s", "0"],
            "--max-plan-age-s",
        ),
        (["reproduce", "--combined", "/tmp/x"], "--combined"),  # without its --surrogate
        (["reproduce", "--precision", "float16"], "--precision"),
        (["reproduce", "--rig", "{bad"], "--rig"),
        (["reproduce", "--error-history", "0"], "--error-history"),
        (["reproduce", "--error-history", "11", "--seeds", "0,1"], "--error-history"),
        (["experiment", "--controller", '{"population": 1}'], "--planner: population"),
        (["experiment", "--controller", '{"colour": 1}'], "--planner: colour"),
        (["experiment", "--reference", '{"kind": "wiggle"}'], "--reference"),
        (["experiment", "--mode", "fast"], "--mode"),
    ],
)
def test_bad_input_exits_2_naming_the_field(args: list[str], field: str) -> None:
    result = runner.invoke(cli, args)
    assert result.exit_code == 2, result.output
    assert field in result.output
    assert len(result.output.strip().splitlines()) == 1


def test_bench_nempc_prints_one_json_line(dlmpc_dir: Path) -> None:
    args = [
        "bench",
        "nempc",
        "--population",
        "32",
        "--horizon",
        "2",
        "--model",
        "surrogate",
        "--repeats",
        "2",
    ]
    result = runner.invoke(cli, [*args, "--dlmpc-dir", str(dlmpc_dir), "--threads", "1", "--json"])
    assert result.exit_code == 0, result.output
    r = json.loads(result.stdout.strip().splitlines()[-1])
    for key in (
        "generation_ms",
        "model_gflop_per_generation",
        "gemm_gflops",
        "roofline_ratio",
        "rollouts_per_s",
    ):
        assert r[key] > 0
    # 12→505→505→8 per state: 2·(12·505 + 505·505 + 505·8) FLOP, × 32 members × 2 steps
    assert r["model_gflop_per_generation"] == pytest.approx(
        2 * (12 * 505 + 505 * 505 + 505 * 8) * 32 * 2 / 1e9
    )
    assert r["rollouts_per_s"] == pytest.approx(32 / (r["generation_ms"] / 1e3))
    # the paper's nets take the fused path; the unfused controller is the baseline timed in the same run
    assert r["fused"] is True and r["unfused_generation_ms"] > 0
    assert r["fused_speedup"] == pytest.approx(r["unfused_generation_ms"] / r["generation_ms"])


def test_experiment_runs_and_writes_its_time_series(dlmpc_dir: Path, tmp_path: Path) -> None:
    args = [
        "experiment",
        "--plant",
        '{"plant": "analytical"}',
        "--model",
        "dlmpc:surrogate",
        "--dlmpc-dir",
        str(dlmpc_dir),
        "--reference",
        '{"kind": "steps", "targets": [[0.3, -0.2]], "hold_s": 0.4}',
        "--controller",
        '{"population": 32, "control_dt": 0.02}',
        "--out",
        str(tmp_path),
        "--data-dir",
        str(tmp_path / "var"),
    ]
    result = runner.invoke(cli, args)
    assert result.exit_code == 0, result.output
    metrics = json.loads(result.stdout.strip().splitlines()[-1])
    assert metrics["n_steps"] == 20 and metrics["mean_error"] > 0
    assert (tmp_path / "timeseries.csv").read_text().count("\n") == 21
    saved = json.loads((tmp_path / "result.json").read_text())
    assert saved["metrics"] == metrics and saved["meta"]["controller"]["population"] == 32
    # recorded in the service's database with the metrics it printed
    with sqlite3.connect(tmp_path / "var" / "softmpc.db") as con:
        rows = con.execute("SELECT status, plant, origin, metrics FROM experiments").fetchall()
    assert len(rows) == 1 and rows[0][:3] == ("succeeded", "analytical", "cli")
    assert json.loads(rows[0][3])["mean_error"] == pytest.approx(metrics["mean_error"])


def test_bench_nempc_times_a_trained_bundle_folded_against_unfused(tmp_path: Path) -> None:
    """``--bundle``: a model folder (a combined model of PaperNets) instead of the paper-size nets; its folded
    path is timed against the unfused controller in the same run, and FLOP are the model's full step."""
    from core.learning.bundle import save_bundle
    from core.learning.config import PaperNetConfig
    from core.learning.networks import PaperNet, StepModel

    torch.manual_seed(0)
    cfg = PaperNetConfig(x_hidden=16, u_hidden=16, out_hidden=32)
    folder = save_bundle(StepModel(PaperNet(cfg), PaperNet(cfg)).eval(), tmp_path / "combined")
    args = ["bench", "nempc", "--bundle", str(folder), "--population", "40", "--horizon", "3"]
    result = runner.invoke(cli, [*args, "--repeats", "2", "--threads", "1", "--json"])
    assert result.exit_code == 0, result.output
    r = json.loads(result.stdout.strip().splitlines()[-1])
    assert r["model"] == "combined" and r["bundle"] == str(folder) and r["fused"] is True
    assert r["unfused_generation_ms"] > 0 and r["fused_speedup"] > 0
    # per net and state: 8·16 + 16·16 + 16·16 (N_x) + 4·16 + 2·16·16 (N_u) + 32·32 + 32·32 + 32·8 (N_out)
    per_net = 8 * 16 + 2 * 16 * 16 + 4 * 16 + 2 * 16 * 16 + 32 * 32 + 32 * 32 + 32 * 8
    assert r["model_gflop_per_generation"] == pytest.approx(2 * 2 * per_net * 40 * 3 / 1e9, rel=0.05)
    missing = runner.invoke(cli, ["bench", "nempc", "--bundle", str(tmp_path / "none")])
    assert missing.exit_code == 2 and "--bundle" in missing.output
