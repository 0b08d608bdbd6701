"""Schema migrations (Alembic): upgrade to head, read the current revision, refuse an out-of-date schema."""

from __future__ import annotations

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine

from app.settings import ROOT


class SchemaOutOfDate(RuntimeError):
    """The database's schema revision is not the code's head revision."""


def alembic_config(url: str | None = None) -> Config:
    """Alembic's config from ``<ROOT>/alembic.ini`` with ``url`` (default: from the settings)."""
    cfg = Config(str(ROOT / "alembic.ini"))
    cfg.set_main_option("script_location", str(ROOT / "migrations"))
    if url:
        cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def head_revision() -> str:
    heads = ScriptDirectory.from_config(alembic_config()).get_heads()
    if len(heads) != 1:
        raise RuntimeError(f"migrations have {len(heads)} heads: {heads}")
    return heads[0]


def current_revision(engine: Engine) -> str | None:
    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def upgrade(url: str, revision: str = "head") -> None:
    """Apply the migrations up to ``revision`` (creates the database file when missing)."""
    command.upgrade(alembic_config(url), revision)


def schema_status(engine: Engine) -> str:
    """ "ok" when the schema is at head, else a sentence saying what is wrong."""
    cur, head = current_revision(engine), head_revision()
    if cur == head:
        return "ok"
    return (
        f"database schema is at revision {cur or 'none (empty database)'}, this softmpc expects {head}: "
        "run `softmpc db upgrade` or start with SOFTMPC_MIGRATE_ON_START=true"
    )


def ensure_schema(engine: Engine, *, migrate: bool) -> None:
    """Upgrade to head when ``migrate``; otherwise raise :class:`SchemaOutOfDate` unless already at head."""
    if migrate:
        upgrade(str(engine.url.render_as_string(hide_password=False)))
        return
    status = schema_status(engine)
    if status != "ok":
        raise SchemaOutOfDate(status)
