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
    ],
)
def test_bad_options_exit_2_naming_the_option(args: list[str], option: str) -> None:
    res = runner.invoke(cli, args)
    assert res.exit_code == 2, res.output
    assert option in res.output


def test_robot_check_passes_against_the_emulator_and_the_emulator_reports_on_sigterm(tmp_path: Path) -> None:
    log = tmp_path / "em.jsonl"
    proc, transport, _ = spawn_emulator("udp", "cli", log)
    try:
        res = runner.invoke(
            cli,
            ["robot-check", "--port", str(transport.port), "--seconds", "0.5", "--watchdog-ms", "1000"],  # type: ignore[union-attr]
        )
        report = json.loads(res.output)
        assert res.exit_code == 0, res.output
        assert report["ok"] and report["link"]["rejected_total"] == 0
        assert report["first_state"][:4] == [8.0, 8.0, 8.0, 8.0]
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
    stats = json.loads(out.strip().splitlines()[-1])["stats"]
    assert stats["commands"] > 0 and stats["estopped_at"] is None
    cmds = [r for r in read_log(log) if r["kind"] == "command"]
    assert cmds and all(r["p_ref"] == [8.0] * 4 for r in cmds)  # the check only ever held the safe pressure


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
