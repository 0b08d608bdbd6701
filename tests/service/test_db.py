"""Records, migrations and the recording helper, on real SQLite files (no server)."""

from __future__ import annotations

import sqlite3
import threading
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import event, inspect, select, text

from app.db.base import Base
from app.db.engine import Database
from app.db.migrate import (
    SchemaOutOfDate,
    current_revision,
    ensure_schema,
    head_revision,
    schema_status,
    upgrade,
)
from app.db.models import Dataset, ImmutableParamsError, Job, MetricPoint
from app.db.recording import record
from app.settings import Settings


@pytest.fixture
def db(tmp_path: Path) -> Database:
    url = f"sqlite:///{tmp_path / 'softmpc.db'}"
    upgrade(url)
    d = Database(url)
    yield d
    d.dispose()


def test_upgrade_from_empty_to_head_has_no_drift(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'm.db'}"
    upgrade(url)
    d = Database(url)
    try:
        assert current_revision(d.engine) == head_revision()
        with d.engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
        assert diff == [], f"models and migrations differ: {diff}"
        tables = set(inspect(d.engine).get_table_names())
        assert {
            "datasets",
            "models",
            "experiments",
            "pipelines",
            "jobs",
            "job_events",
            "metric_points",
        } <= tables
        fks = inspect(d.engine).get_foreign_keys("models")
        assert all(fk["name"] for fk in fks)  # the naming convention names every constraint
    finally:
        d.dispose()


def test_downgrade_to_base_and_back(tmp_path: Path) -> None:
    from alembic import command

    from app.db.migrate import alembic_config

    url = f"sqlite:///{tmp_path / 'm.db'}"
    upgrade(url)
    command.downgrade(alembic_config(url), "base")
    d = Database(url)
    try:
        assert current_revision(d.engine) is None
        upgrade(url)
        assert schema_status(d.engine) == "ok"
    finally:
        d.dispose()


def test_out_of_date_schema_is_refused_with_a_clear_message(tmp_path: Path) -> None:
    d = Database(f"sqlite:///{tmp_path / 'old.db'}")
    try:
        with pytest.raises(SchemaOutOfDate, match="softmpc db upgrade"):
            ensure_schema(d.engine, migrate=False)
        ensure_schema(d.engine, migrate=True)
        ensure_schema(d.engine, migrate=False)  # at head now: accepted
    finally:
        d.dispose()


def test_service_refuses_to_start_on_old_schema_when_not_migrating(tmp_path: Path) -> None:
    import asyncio

    from app.api.service import startup

    class _App:
        class state:
            settings = Settings(data_dir=tmp_path, migrate_on_start=False, live=False)

    with pytest.raises(SchemaOutOfDate, match="expects"):
        asyncio.run(startup(_App()))  # type: ignore[arg-type]


def test_pragmas_and_begin_immediate(db: Database) -> None:
    statements: list[str] = []
    event.listen(db.engine, "before_cursor_execute", lambda c, cur, stmt, *a: statements.append(stmt))
    with db.write() as s:
        assert s.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert s.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert s.execute(text("PRAGMA busy_timeout")).scalar() >= 5000
        assert s.execute(text("PRAGMA synchronous")).scalar() == 1  # NORMAL
    with db.read() as s:
        s.execute(text("SELECT 1"))
    assert statements[0] == "BEGIN IMMEDIATE" and "BEGIN" in statements


def test_writers_wait_instead_of_failing(db: Database) -> None:
    """Two threads interleaving read-then-write transactions: BEGIN IMMEDIATE serialises them, none fails."""
    errors: list[BaseException] = []

    def writer(k: int) -> None:
        try:
            for i in range(30):
                with db.write() as s:
                    n = s.scalar(select(MetricPoint.id).order_by(MetricPoint.id.desc()).limit(1)) or 0
                    s.add(MetricPoint(record_type="job", record_id=k, name="x", step=i, value=float(n)))
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    with db.read() as s:
        assert len(s.scalars(select(MetricPoint)).all()) == 120


def test_params_immutable_once_started(db: Database) -> None:
    with db.write() as s:
        ds = Dataset(name="a", status="queued", params={"runs": 1})
        s.add(ds)
    with db.write() as s:
        d = s.get(Dataset, ds.id)
        d.params = {"runs": 2}  # still queued: allowed
        d.status = "running"
    with pytest.raises(ImmutableParamsError), db.write() as s:
        d = s.get(Dataset, ds.id)
        d.params = {"runs": 3}
    with db.read() as s:
        assert s.get(Dataset, ds.id).params == {"runs": 2}


def test_job_events_cascade_with_foreign_keys(db: Database) -> None:
    from app.jobs import store

    with db.write() as s:
        job = store.enqueue(s, "sleep", {"seconds": 1})
        jid = job.id
    with db.write() as s:
        s.delete(s.get(Job, jid))
    con = sqlite3.connect(db.engine.url.database)
    assert con.execute("SELECT count(*) FROM job_events WHERE job_id = ?", (jid,)).fetchone()[0] == 0


def test_recording_helper_records_success_and_failure(tmp_path: Path) -> None:
    data = tmp_path / "var"
    with record("dataset", params={"plant": "rig", "runs": 1}, seed=3, data_dir=data, tags=["cli"]) as rec:
        (rec.artifact_dir / "metadata.json").write_text("{}")
        rec.set_metrics({"runs": 1, "bad": float("nan")})
        rec.add_series("loss", [(0, 1.0), (1, 0.5)])
        rec.set(plant="rig", runs=1)
    with pytest.raises(RuntimeError, match="boom"), record("model", params={}, data_dir=data) as rec2:
        raise RuntimeError("boom")
    d = Database(Settings(data_dir=data).db_url)
    try:
        with d.read() as s:
            ds = s.get(Dataset, rec.id)
            assert (ds.status, ds.origin, ds.seed, ds.plant, ds.tags) == (
                "succeeded",
                "cli",
                3,
                "rig",
                ["cli"],
            )
            reasons = ds.metrics.pop("null_reasons")  # a non-finite metric is null, and says why
            assert set(reasons) == {"bad"}
            assert (
                ds.metrics == {"runs": 1, "bad": None} and ds.artifact_dir == f"artifacts/datasets/{rec.id}"
            )
            pts = s.scalars(select(MetricPoint.value).where(MetricPoint.record_id == rec.id)).all()
            assert pts == [1.0, 0.5]
            from app.db.models import Model

            m = s.get(Model, rec2.id)
            assert m.status == "failed" and "boom" in m.error
    finally:
        d.dispose()


def test_rows_survive_every_migration_from_the_first_revision(tmp_path: Path) -> None:
    """Rows written at the first revision are intact at head (meaningful as soon as a second revision lands:
    every data-changing migration must carry the data through)."""
    from alembic.script import ScriptDirectory

    from app.db.migrate import alembic_config

    url = f"sqlite:///{tmp_path / 'm.db'}"
    script = ScriptDirectory.from_config(alembic_config(url))
    first = list(script.walk_revisions())[-1].revision
    upgrade(url, first)
    con = sqlite3.connect(tmp_path / "m.db")
    con.execute(
        "INSERT INTO jobs (id, kind, status, params, attempt, progress, message, cancel_requested, created_at) "
        "VALUES (1, 'dataset', 'succeeded', '{\"runs\": 2}', 1, 1.0, '', 0, '2026-01-01 00:00:00')"
    )
    con.execute(
        "INSERT INTO datasets (id, name, status, params, metrics, tags, notes, created_at, software_version, "
        "code_revision, origin, plant, job_id) VALUES (1, 'kept', 'succeeded', '{\"runs\": 2}', '{\"samples\": 7}', "
        "'[\"a\"]', 'n', '2026-01-01 00:00:00', '0.1.0', 'x', 'cli', 'rig', 1)"
    )
    con.commit()
    con.close()
    upgrade(url)
    d = Database(url)
    try:
        with d.read() as s:
            ds = s.get(Dataset, 1)
            assert (ds.name, ds.params, ds.metrics, ds.tags, ds.plant, ds.job_id) == (
                "kept", {"runs": 2}, {"samples": 7}, ["a"], "rig", 1,
            )  # fmt: skip
            assert s.get(Job, 1).params == {"runs": 2}
    finally:
        d.dispose()
