"""The ``softmpc`` command line. Each area registers its commands from its own module."""

from __future__ import annotations

import importlib

import typer

from app.cli.common import bench
from core.parallel import flush_denormals
from core.version import __version__

cli = typer.Typer(
    name="softmpc",
    help="Model-based control of soft robots with hybrid first-principles and learned models.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

#: Modules under app.cli that define ``register(cli)``; each area owns its own.
COMMAND_MODULES = (
    "serve",
    "physics",
    "learning",
    "control",
    "planners",
    "hardware",
    "db",
    "live",
    "cluster",
    "export",
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"softmpc {__version__}")
        raise typer.Exit()


@cli.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version."
    ),
) -> None:
    """softmpc: physics → data → models → control → experiments → records → views."""


for _name in COMMAND_MODULES:
    importlib.import_module(f"app.cli.{_name}").register(cli)
cli.add_typer(bench, name="bench")


def main() -> None:
    flush_denormals()  # before any thread is started: every thread of the process inherits it (core.parallel)
    cli()


if __name__ == "__main__":
    main()
