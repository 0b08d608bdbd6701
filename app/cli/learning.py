"""CLI commands of this area (registered by app.cli.main)."""

from __future__ import annotations

import typer


def register(cli: typer.Typer) -> None:
    """Add this area's commands to ``cli``."""
