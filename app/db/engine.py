"""The SQLite engine as platform.md prescribes, and sessions.

Per connection: WAL, a busy timeout, foreign keys on, synchronous=NORMAL. pysqlite's implicit BEGIN is
disabled and every transaction is opened by us: ``BEGIN IMMEDIATE`` for writers (so a transaction that reads
then writes waits for the lock instead of failing with SQLITE_BUSY), plain ``BEGIN`` for read-only sessions.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

BUSY_TIMEOUT_MS = 15_000
#: The collation that orders names naturally ("run 9" before "run 10"; case ignored), on every connection.
NATURAL = "natural"
_DIGITS = re.compile(r"(\d+)")


def natural_key(text: str) -> tuple[tuple[str | int, ...], str]:
    """Sort key of ``text``: text and digit runs alternating (runs of digits as numbers, text case-folded),
    then ``text`` itself (so that only equal strings compare equal)."""
    parts = _DIGITS.split(text.casefold())
    return tuple(int(p) if i % 2 else p for i, p in enumerate(parts)), text


def natural_compare(a: str, b: str) -> int:
    """SQLite collation :data:`NATURAL`: -1, 0 or 1 as ``a`` sorts before, with or after ``b``."""
    ka, kb = natural_key(a), natural_key(b)
    return (ka > kb) - (ka < kb)


def _sqlite_path(url: str) -> Path | None:
    u = make_url(url)
    if u.get_backend_name() != "sqlite" or not u.database or u.database == ":memory:":
        return None
    return Path(u.database)


def make_engine(url: str, **kwargs: Any) -> Engine:
    """An engine for ``url``; for SQLite the file's directory is created and the pragmas are installed."""
    path = _sqlite_path(url)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        kwargs.setdefault("connect_args", {}).update(
            {"timeout": BUSY_TIMEOUT_MS / 1000, "check_same_thread": False}
        )
    engine = create_engine(url, **kwargs)
    if engine.dialect.name == "sqlite":
        _install_sqlite_events(engine)
    return engine


def _install_sqlite_events(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _connect(dbapi_conn: Any, _record: Any) -> None:
        dbapi_conn.isolation_level = None  # we emit BEGIN ourselves (below)
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()
        dbapi_conn.create_collation(NATURAL, natural_compare)

    @event.listens_for(engine, "begin")
    def _begin(conn: Any) -> None:
        mode = conn.get_execution_options().get("sqlite_begin", "IMMEDIATE")
        conn.exec_driver_sql("BEGIN" if mode == "DEFERRED" else "BEGIN IMMEDIATE")


class Database:
    """An engine plus two session factories: ``write()`` (BEGIN IMMEDIATE) and ``read()`` (deferred)."""

    def __init__(self, url: str, **engine_kwargs: Any) -> None:
        self.url = url
        self.engine = make_engine(url, **engine_kwargs)
        self._write = sessionmaker(self.engine, expire_on_commit=False)
        reader = self.engine.execution_options(sqlite_begin="DEFERRED")
        self._read = sessionmaker(reader, expire_on_commit=False)

    @contextmanager
    def write(self) -> Iterator[Session]:
        """A short write transaction: committed on exit, rolled back on an exception."""
        with self._write() as session, session.begin():
            yield session

    @contextmanager
    def read(self) -> Iterator[Session]:
        """A read-only session (never commits). Closing it ends the transaction without expiring the objects
        read, so they stay usable (detached) after the block."""
        with self._read() as session:
            yield session

    def session(self) -> Session:
        """A write-capable session the caller manages (used per API request)."""
        return self._write()

    def dispose(self) -> None:
        self.engine.dispose()
