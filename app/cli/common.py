"""Helpers shared by the CLI commands."""

from __future__ import annotations

import json
from typing import Any, NoReturn

import typer


def fail(message: str) -> NoReturn:
    """Bad input: print one line naming the problem to stderr and exit with code 2."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)


def parse_json(option: str, text: str | None, default: Any = None) -> Any:
    """Parse a JSON option value, failing with exit 2 and the option's name."""
    if text is None:
        return default
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        fail(f"{option}: not valid JSON ({exc.msg} at position {exc.pos})")


#: ``softmpc bench ...``: benchmarks from every area register here (``@bench.command("sim")`` ...).
bench = typer.Typer(
    help="Benchmarks: speed measured as ratios against a baseline in the same run.", no_args_is_help=True
)
