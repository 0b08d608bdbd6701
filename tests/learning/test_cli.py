"""The CLI: softmpc train surrogate|error, softmpc evaluate, bad input → exit 2 naming the field."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest
from typer.testing import CliRunner

from app.cli.main import cli
from core.data.format import Dataset, Run, save_dataset
from core.learning.bundle import load_bundle, read_metadata

runner = CliRunner()
SMALL = json.dumps({"stages": [{"horizon": 3, "epochs": 1}], "windows_per_epoch": 64, "val_windows": 16})


@pytest.fixture(scope="module")
def datasets(tmp_path_factory: pytest.TempPathFactory, sim_runs: list[Run], rig_runs: list[Run]) -> Path:
    root = tmp_path_factory.mktemp("ds")
    save_dataset(Dataset(sim_runs, {"plant": {"kind": "standin-sim"}}), root / "sim")
    save_dataset(Dataset(rig_runs, {"plant": {"kind": "standin-rig"}}), root / "rig")
    return root


def test_train_both_networks_then_evaluate(datasets: Path, tmp_path: Path) -> None:
    sim, comb, ev = tmp_path / "sim", tmp_path / "comb", tmp_path / "eval"
    var = tmp_path / "var"
    r = runner.invoke(
        cli, ["train", "surrogate", "--dataset", str(datasets / "sim"), "--preset", "smoke", "--out", str(sim),
              "--set", SMALL, "--seed", "2", "--data-dir", str(var)],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    meta = read_metadata(sim)
    assert meta["kind"] == "surrogate" and meta["seed"] == 2
    assert meta["dataset"]["hash"] == json.loads((datasets / "sim" / "metadata.json").read_text())["hash"]
    assert meta["train_config"]["stages"] == [{"horizon": 3, "epochs": 1}]
    r = runner.invoke(
        cli, ["train", "error", "--dataset", str(datasets / "rig"), "--base", str(sim), "--preset", "smoke",
              "--out", str(comb), "--set", SMALL, "--data-dir", str(var)],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert load_bundle(comb).kind == "combined"  # type: ignore[union-attr]
    # both runs are records in the service's database, with their training curves as metric series
    with sqlite3.connect(var / "softmpc.db") as con:
        models = con.execute("SELECT kind, status, seed, origin FROM models ORDER BY id").fetchall()
        n_loss = con.execute("SELECT count(*) FROM metric_points WHERE name = 'val_loss'").fetchone()[0]
    assert models == [("surrogate", "succeeded", 2, "cli"), ("combined", "succeeded", 0, "cli")]
    assert n_loss >= 2
    assert read_metadata(comb)["base"]["id"] == meta["id"]
    r = runner.invoke(
        cli, ["evaluate", "--models", f"sim={sim},comb={comb}", "--dataset", str(datasets / "rig"),
              "--out", str(ev), "--guards-ablation"],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    summary = json.loads((ev / "summary.json").read_text())
    assert set(summary["dataset"]) == {"sim", "comb", "sim (no guards)", "comb (no guards)"}
    assert (ev / "horizon_dataset.png").is_file()


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["train", "surrogate", "--dataset", "/nonexistent", "--out", "x"], "--dataset"),
        (["train", "surrogate", "--dataset", "{sim}", "--out", "x", "--preset", "huge"], "--preset"),
        (["train", "surrogate", "--dataset", "{sim}", "--out", "x", "--set", "{{"], "--set"),
        (["train", "surrogate", "--dataset", "{sim}", "--out", "x", "--set", '{"lr": -1}'], "--set: lr"),
        (["train", "error", "--dataset", "{rig}", "--out", "x", "--base", "/nonexistent"], "--base"),
        (["evaluate", "--models", "/nonexistent", "--out", "x"], "--models"),
        (["evaluate", "--models", "analytical", "--out", "x", "--plant", "moon"], "--plant"),
    ],
)
def test_bad_input_exits_2_naming_the_field(datasets: Path, args: list[str], field: str) -> None:
    args = [a.replace("{sim}", str(datasets / "sim")).replace("{rig}", str(datasets / "rig")) for a in args]
    r = runner.invoke(cli, args)
    assert r.exit_code == 2, r.output
    assert field in r.output


def test_bench_learning_reports_speeds_against_the_paper_net() -> None:
    r = runner.invoke(
        cli,
        [
            "bench",
            "learning",
            "--population",
            "16",
            "--steps",
            "2",
            "--repeats",
            "1",
            "--threads",
            "1",
            "--train-batch",
            "8",
            "--train-horizon",
            "2",
        ],
    )
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    paper = out["models"]["paper 256/512"]
    assert paper["inference_speedup_vs_paper"] == 1.0
    assert {"inference_sample_steps_per_s", "train_sample_steps_per_s"} <= set(out["models"]["quick 128/256"])
