"""``softmpc db``: the records database: migrate it to head, check its schema and integrity."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:
    from app.db.engine import Database

db_app = typer.Typer(help="The records database: upgrade, current revision, integrity.", no_args_is_help=True)


def register(cli: typer.Typer) -> None:
    cli.add_typer(db_app, name="db")


def _database(data_dir: Path | None) -> Database:
    from app.db.engine import Database
    from app.settings import Settings

    settings = Settings(data_dir=data_dir) if data_dir is not None else Settings()
    settings.resolved_data_dir.mkdir(parents=True, exist_ok=True)
    return Database(settings.db_url)


@db_app.command("upgrade")
def upgrade(
    data_dir: Path | None = typer.Option(
        None, help="Database and artifacts [env SOFTMPC_DATA_DIR, default ./var]"
    ),
) -> None:
    """Migrate the database to the code's schema (head)."""
    from app.db.migrate import ensure_schema, head_revision

    db = _database(data_dir)
    try:
        ensure_schema(db.engine, migrate=True)
        typer.echo(f"{db.url}: at {head_revision()}")
    finally:
        db.dispose()


@db_app.command("check")
def check(
    data_dir: Path | None = typer.Option(
        None, help="Database and artifacts [env SOFTMPC_DATA_DIR, default ./var]"
    ),
) -> None:
    """Exit 0 when the schema is at head and SQLite's integrity_check passes; else print why and exit 1."""
    from sqlalchemy import text

    from app.db.migrate import schema_status

    db = _database(data_dir)
    try:
        status = schema_status(db.engine)
        with db.read() as s:
            integrity = s.execute(text("PRAGMA integrity_check")).scalar()
    finally:
        db.dispose()
    typer.echo(f"schema: {status}\nintegrity: {integrity}")
    if status != "ok" or integrity != "ok":
        raise typer.Exit(code=1)
