"""The CLI's contract: --version, --help on every command, one-line errors with exit code 2."""

from __future__ import annotations

import subprocess
import sys

import pytest
import typer.main
from typer.testing import CliRunner

from app.cli.main import cli
from core.version import __version__

runner = CliRunner()


def _all_command_paths() -> list[list[str]]:
    root = typer.main.get_command(cli)
    paths: list[list[str]] = []

    def walk(cmd: object, path: list[str]) -> None:
        paths.append(path)
        # typer vendors its own click: duck-type groups by their sub-commands
        for name, sub in getattr(cmd, "commands", {}).items():
            walk(sub, [*path, name])

    walk(root, [])
    return paths


def test_version_prints_the_package_version() -> None:
    result = runner.invoke(cli, ["--version"])
    assert result.exit_code == 0
    assert result.output.strip() == f"softmpc {__version__}"


def test_the_foundation_commands_exist() -> None:
    names = {p[0] for p in _all_command_paths() if p}
    assert {"serve", "bench"} <= names


@pytest.mark.parametrize("path", _all_command_paths(), ids=lambda p: " ".join(p) or "softmpc")
def test_every_command_has_help(path: list[str]) -> None:
    result = runner.invoke(cli, [*path, "--help"])
    assert result.exit_code == 0, result.output
    assert "Usage:" in result.output


def test_serve_refuses_a_public_bind_without_a_token(tmp_path) -> None:  # type: ignore[no-untyped-def]
    proc = subprocess.run(
        [sys.executable, "-m", "app.cli.main", "serve", "--host", "0.0.0.0", "--data-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
        env={"PATH": "/usr/bin:/bin", "SOFTMPC_API_TOKEN": ""},
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "SOFTMPC_API_TOKEN" in lines[0]


def test_serve_rejects_an_out_of_range_port_naming_it(tmp_path) -> None:  # type: ignore[no-untyped-def]
    result = runner.invoke(cli, ["serve", "--port", "70000", "--data-dir", str(tmp_path)])
    assert result.exit_code == 2
    assert "port" in result.output
