"""``softmpc robot-emulator`` / ``robot-check`` / ``robot-estop``: bad input exits 2 naming the option; the
check passes against a healthy emulator and fails against nothing."""

from __future__ import annotations

import json
import signal
import socket
from pathlib import Path

import pytest
from typer.testing import CliRunner

from app.cli.main import cli
from tests.hardware.conftest import read_log, spawn_emulator

runner = CliRunner()


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["robot-emulator", "--transport", "can"], "--transport"),
        (["robot-emulator", "--plant", "teapot", "--port", "0", "--duration", "0.1"], "--plant"),
        (["robot-emulator", "--plant", "{not json", "--port", "0"], "--plant"),
        (["robot-emulator", "--loss", "1.5", "--port", "0"], "--loss"),
        (["robot-emulator", "--transport", "ros2", "--domain-id", "999"], "--domain-id"),
        (["robot-check", "--seconds", "0"], "--seconds"),
        (["robot-check", "--watchdog-ms", "-1"], "--watchdog-ms"),
        (["bench", "hardware", "--transport", "serial"], "--transport"),
        (["robot-collect", "--out", "x", "--runs", "0"], "--runs"),
        (["robot-collect", "--out", "x", "--signal", "[1]"], "--signal"),
        (["robot-collect", "--out", "x", "--safety", '{"p_max": 900}'], "--safety"),
    ],
)
def test_bad_options_exit_2_naming_the_option(args: list[str], option: str) -> None:
    res = runner.invoke(cli, args)
    assert res.exit_code == 2, res.output
    assert option in res.output


def test_robot_check_then_robot_collect_against_the_emulator_which_reports_on_sigterm(tmp_path: Path) -> None:
    from core.data.format import load_dataset

    log = tmp_path / "em.jsonl"
    proc, transport, _ = spawn_emulator("udp", "cli", log)
    try:
        port = str(transport.port)  # type: ignore[union-attr]
        # the emulator sends 400 Hz; --rate 100 asks for 80 Hz at least, which a machine this busy still delivers
        args = ["robot-check", "--port", port, "--seconds", "0.5", "--watchdog-ms", "2000", "--rate", "100"]
        res = runner.invoke(cli, args)
        report = json.loads(res.output)
        assert res.exit_code == 0, res.output
        assert report["ok"] and report["link"]["rejected_total"] == 0
        assert report["first_state"][:4] == [8.0, 8.0, 8.0, 8.0]
        n_check = len([r for r in read_log(log) if r["kind"] == "command"])
        args = [
            "robot-collect",
            "--out",
            str(tmp_path / "ds"),
            "--port",
            port,
            "--runs",
            "1",
            "--duration",
            "0.5",
        ]
        res = runner.invoke(
            cli,
            [
                *args,
                "--safety",
                '{"watchdog_s": 2.0, "hold_limit_s": 5.0}',
                "--data-dir",
                str(tmp_path / "var"),
            ],
        )
        assert res.exit_code == 0, res.output
        summary = json.loads(res.stdout.strip().splitlines()[-1])
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
    stats = json.loads(out.strip().splitlines()[-1])["stats"]
    assert stats["commands"] > 0 and stats["estopped_at"] is None
    cmds = [r for r in read_log(log) if r["kind"] == "command"]
    assert n_check > 0 and all(r["p_ref"] == [8.0] * 4 for r in cmds[:n_check])  # the check held 8 kPa only
    assert any(max(r["p_ref"]) > 8.0 for r in cmds[n_check:])  # the collection's square waves reached it
    ds = load_dataset(tmp_path / "ds")
    assert len(ds.runs) == 1 and len(ds.runs[0].t) == 501
    assert ds.metadata["plant"]["kind"] == "hardware"
    # recorded in the database like every dataset: the API lists it with its parameters and artifact directory
    from app.db.engine import Database
    from app.db.models import Dataset

    db = Database(f"sqlite:///{tmp_path / 'var' / 'softmpc.db'}")
    try:
        with db.read() as s:
            rec = s.get(Dataset, summary["record_id"])
            assert rec is not None and rec.status == "succeeded" and rec.origin == "cli"
            assert rec.plant == "hardware" and rec.runs == 1 and "hardware" in rec.tags
            assert rec.params["hardware"]["transport"]["port"] == int(port)
            assert str(rec.artifact_dir).rstrip("/").endswith("ds")
    finally:
        db.dispose()


def test_robot_check_fails_when_nothing_answers() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        res = runner.invoke(cli, ["robot-check", "--port", str(port), "--timeout", "0.3"])
    assert res.exit_code == 1
    assert "no state from the robot" in json.loads(res.output)["error"]


def test_robot_estop_with_an_empty_registry(tmp_path: Path) -> None:
    res = runner.invoke(cli, ["robot-estop", "--registry", str(tmp_path)])
    assert res.exit_code == 0
    assert json.loads(res.stdout[: res.stdout.rindex("}") + 1])["stopped"] == []
