"""`softmpc simulate`, `softmpc dataset generate`: JSON round-trip and exit 2 with a message for bad input."""

from __future__ import annotations

import json
import sqlite3

import numpy as np
import pytest
from typer.testing import CliRunner

from app.cli.main import cli
from core.data.format import load_dataset
from core.physics.model import rk4_step
from core.state import STATE_NAMES, STATE_UNITS

runner = CliRunner()


def _sim(*args: str) -> dict:
    res = runner.invoke(cli, ["simulate", *args])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def test_simulate_analytical_round_trips_and_matches_the_model() -> None:
    out = _sim("--plant", "analytical", "--u", "[300, 8, 100, 8]", "--dt", "0.01", "--steps", "5")
    assert out["state_names"] == list(STATE_NAMES) and out["units"] == list(STATE_UNITS)
    assert len(out["x"]) == 6 and len(out["t"]) == 6 and out["t"][-1] == pytest.approx(0.05)
    assert out["x"][0] == [8.0, 8.0, 8.0, 8.0, 0.0, 0.0, 0.0, 0.0]
    x = np.array(out["x"][0])
    for _ in range(20):  # two output steps of 10 ms
        x = rk4_step(x, np.array([300.0, 8, 100, 8]), 1e-3)
    assert np.allclose(out["x"][2], x, rtol=1e-12, atol=1e-12)


def test_simulate_params_x0_and_command_lists() -> None:
    cmds = json.dumps([[200, 8, 8, 8], [8, 200, 8, 8]])
    a = _sim(
        "--plant",
        "analytical",
        "--u",
        cmds,
        "--dt",
        "0.02",
        "--steps",
        "2",
        "--params",
        '{"k_s": 18, "g0": 0}',
    )
    b = _sim("--plant", "analytical", "--u", cmds, "--dt", "0.02", "--steps", "2")
    assert abs(a["x"][1][6]) > abs(b["x"][1][6])  # softer joint bends further
    c = _sim(
        "--plant",
        "analytical",
        "--u",
        "[8,8,8,8]",
        "--dt",
        "0.02",
        "--steps",
        "1",
        "--x0",
        "[8,8,8,8,0,0,0.5,0]",
    )
    assert c["x"][0][6] == 0.5 and c["x"][1][6] < 0.5


def test_simulate_rig_reports_sensors_unless_truth() -> None:
    args = ["--plant", "rig", "--u", "[300, 100, 200, 200]", "--dt", "0.05", "--steps", "4", "--seed", "3"]
    meas, truth = _sim(*args), _sim(*args, "--truth")
    assert meas["x"][0] == truth["x"][0]  # x0 first
    assert not np.allclose(meas["x"][1:], truth["x"][1:])
    assert np.allclose(np.array(meas["x"])[1:, 6:], np.array(truth["x"])[1:, 6:], atol=0.05)
    assert _sim(*args) == meas  # seeded


def test_simulate_learned_paper_networks(dlmpc_dir) -> None:
    default = _sim("--plant", "learned", "--u", "[300, 100, 200, 200]", "--dt", "0.02", "--steps", "5")
    assert (
        len(default["x"]) == 6
    )  # no params: the learned plant is the paper's networks (the CLI knows where)
    p = json.dumps({"dlmpc_dir": str(dlmpc_dir)})
    out = _sim(
        "--plant", "learned", "--params", p, "--u", "[300, 100, 200, 200]", "--dt", "0.02", "--steps", "50"
    )
    assert len(out["x"]) == 51 and out["x"][-1][6] > 0.5
    res = runner.invoke(
        cli,
        [
            "simulate",
            "--plant",
            "learned",
            "--params",
            p,
            "--u",
            "[300,100,200,200]",
            "--dt",
            "0.01",
            "--steps",
            "2",
        ],
    )
    assert res.exit_code == 2 and "--dt" in res.output


BAD = [
    (["--plant", "wobbly", "--u", "[8,8,8,8]", "--dt", "0.01", "--steps", "1"], "--plant"),
    (["--plant", "analytical", "--u", "[8,8,8]", "--dt", "0.01", "--steps", "1"], "--u"),
    (["--plant", "analytical", "--u", "[8,8,8,NaN]", "--dt", "0.01", "--steps", "1"], "--u"),
    (["--plant", "analytical", "--u", "[8,8,8,900]", "--dt", "0.01", "--steps", "1"], "outside"),
    (
        ["--plant", "analytical", "--u", "[[8,8,8,8]]", "--dt", "0.01", "--steps", "3"],
        "one 4-vector per step",
    ),
    (["--plant", "analytical", "--u", "{not json", "--dt", "0.01", "--steps", "1"], "not valid JSON"),
    (["--plant", "analytical", "--u", "[8,8,8,8]", "--dt", "-1", "--steps", "1"], "--dt"),
    (["--plant", "analytical", "--u", "[8,8,8,8]", "--dt", "0.01", "--steps", "0"], "--steps"),
    (["--plant", "analytical", "--u", "[8,8,8,8]", "--dt", "0.01", "--steps", "1", "--x0", "[1,2]"], "--x0"),
    (
        [
            "--plant",
            "analytical",
            "--u",
            "[8,8,8,8]",
            "--dt",
            "0.01",
            "--steps",
            "1",
            "--x0",
            "[8,8,8,8,0,0,9,0]",
        ],
        "--x0",
    ),
    (
        [
            "--plant",
            "analytical",
            "--u",
            "[8,8,8,8]",
            "--dt",
            "0.01",
            "--steps",
            "1",
            "--params",
            '{"kk": 1}',
        ],
        "kk",
    ),
    (
        [
            "--plant",
            "analytical",
            "--u",
            "[8,8,8,8]",
            "--dt",
            "0.01",
            "--steps",
            "1",
            "--params",
            '{"m": -1}',
        ],
        "m",
    ),
    (
        [
            "--plant",
            "rig",
            "--u",
            "[8,8,8,8]",
            "--dt",
            "0.01",
            "--steps",
            "1",
            "--params",
            '{"sample_hz": 5}',
        ],
        "sample_hz",
    ),
    (["--plant", "rig", "--u", "[8,8,8,8]", "--dt", "0.0025", "--steps", "1"], "multiple"),
    (
        [
            "--plant",
            "learned",
            "--u",
            "[8,8,8,8]",
            "--dt",
            "0.02",
            "--steps",
            "1",
            "--params",
            '{"dlmpc_dir": "/nonexistent"}',
        ],
        "--params",
    ),
    (
        [
            "--plant",
            "learned",
            "--params",
            '{"teapot": 1}',
            "--u",
            "[8,8,8,8]",
            "--dt",
            "0.02",
            "--steps",
            "1",
        ],
        "teapot",
    ),
]


@pytest.mark.parametrize(("args", "needle"), BAD)
def test_simulate_bad_input_exits_2_with_one_line(args: list[str], needle: str) -> None:
    res = runner.invoke(cli, ["simulate", *args])
    assert res.exit_code == 2, res.output
    assert needle in res.output


def test_dataset_generate_writes_a_dataset(tmp_path) -> None:
    out = tmp_path / "ds"
    res = runner.invoke(
        cli,
        [
            "dataset",
            "generate",
            "--plant",
            "analytical",
            "--preset",
            "smoke",
            "--runs",
            "1",
            "--duration",
            "1",
            "--seed",
            "4",
            "--out",
            str(out),
            "--data-dir",
            str(tmp_path / "var"),
        ],
    )
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary["samples"] == 1001 and summary["out"] == str(out)
    ds = load_dataset(out)
    assert ds.metadata["seed"] == 4 and len(ds.runs) == 1
    # the CLI records into the same database the service uses
    with sqlite3.connect(tmp_path / "var" / "softmpc.db") as con:
        rows = con.execute("SELECT id, status, seed, origin FROM datasets").fetchall()
    assert rows == [(summary["record_id"], "succeeded", 4, "cli")]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--plant", "learned"], "--plant"),
        (["--plant", "rig", "--preset", "huge"], "--preset"),
        (["--plant", "rig", "--runs", "0"], "--runs"),
        (["--plant", "rig", "--duration", "-3"], "--duration"),
        (["--plant", "rig", "--rig", '{"l9": true}'], "l9"),
        (["--plant", "analytical", "--rig", '{"l1_params": false}'], "--rig"),
        (
            ["--plant", "analytical", "--signal", '{"kind": "wobble"}', "--duration", "0.1", "--runs", "1"],
            "signal.kind",
        ),
    ],
)
def test_dataset_generate_bad_input_exits_2(args: list[str], needle: str, tmp_path) -> None:
    res = runner.invoke(cli, ["dataset", "generate", *args, "--out", str(tmp_path / "x")])
    assert res.exit_code == 2, res.output
    assert needle in res.output
