"""Recording helper for the CLI: a command's run becomes a record in the same database the service uses.

Usage (``softmpc dataset``, ``train``, ``experiment``, ``reproduce`` ...)::

    from app.db.recording import record

    with record("dataset", params=spec, seed=seed, data_dir=data_dir, artifact_dir=out) as rec:
        ds = generate_dataset(...)
        save_dataset(ds, rec.artifact_dir)
        rec.set_metrics({"runs": len(ds.runs)})
        rec.add_series("run_duration_s", [(0, 2.0), (1, 2.0)])
        rec.set(plant="rig", runs=2, duration_s=2.0)

The record is ``running`` inside the block, ``succeeded`` after it, ``failed`` (with the error) when it raises
and ``cancelled`` on Ctrl-C (the error says what was kept: the artifact files written so far, or nothing); the
exception propagates. A diverging run is still recorded: a non-finite summary metric is stored as null and its
reason under ``metrics["null_reasons"]``; non-finite points of a series are not stored (the metric_points value
column is NOT NULL) and counted there (``"series.<name>"``). :func:`finite_point_rows` does the same for any
writer of metric points (the job workers). ``artifact_dir`` defaults to
``<data_dir>/artifacts/<type>s/<id>`` (created); an explicit directory outside the data directory is recorded
as an absolute path (the API lists such records but serves files only from inside the data directory).
``data_dir`` defaults to ``Settings().data_dir`` (``./var``); the schema is migrated to head first.
Writes are a few short BEGIN IMMEDIATE transactions, safe while the service runs.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import insert

from app.db.base import json_safe, utcnow
from app.db.engine import Database
from app.db.migrate import ensure_schema, schema_status
from app.db.models import RECORD_CLASSES, RECORD_TYPES, MetricPoint
from core.version import __version__, code_revision

#: The metrics key that says why a metric is null (name → reason).
NULL_REASONS = "null_reasons"


def _non_finite(value: Any) -> str | None:
    """``"nan"``, ``"inf"`` or ``"-inf"`` for a non-finite float (numpy scalars too), else None."""
    try:
        f = float(value)
    except (TypeError, ValueError, OverflowError):
        return None
    if isinstance(value, bool) or math.isfinite(f):
        return None
    return "nan" if math.isnan(f) else ("inf" if f > 0 else "-inf")


def null_reasons(metrics: dict[str, Any], prefix: str = "") -> dict[str, str]:
    """Dotted name → reason for every non-finite number in ``metrics`` (nested dicts and lists included)."""
    out: dict[str, str] = {}
    stack: list[tuple[str, Any]] = [(f"{prefix}{k}", v) for k, v in metrics.items()]
    while stack:
        name, value = stack.pop()
        if isinstance(value, dict):
            stack.extend((f"{name}.{k}", v) for k, v in value.items())
        elif isinstance(value, list | tuple):
            stack.extend((f"{name}[{i}]", v) for i, v in enumerate(value))
        elif (kind := _non_finite(value)) is not None:
            out[name] = f"non-finite value ({kind}): the run diverged or the metric is undefined"
    return out


def finite_point_rows(rows: Iterable[dict[str, Any]]) -> tuple[list[dict[str, Any]], dict[str, str]]:
    """Metric-point rows (``value`` a number) without the non-finite ones, and ``"series.<name>"`` → reason for
    each series that lost points (what a writer puts under ``metrics["null_reasons"]``): never an IntegrityError."""
    kept: list[dict[str, Any]] = []
    dropped: dict[str, int] = {}
    for row in rows:
        if _non_finite(row.get("value")) is not None or row.get("value") is None:
            dropped[str(row.get("name"))] = dropped.get(str(row.get("name")), 0) + 1
        else:
            kept.append({**row, "value": float(row["value"]), "step": float(row["step"])})
    reasons = {
        f"series.{n}": f"{c} non-finite point(s) not stored (the run diverged)" for n, c in dropped.items()
    }
    return kept, reasons


class Recording:
    """Handle of the record being written (see the module docstring)."""

    def __init__(
        self, db: Database, record_type: str, record_id: int, artifact_dir: Path, data_dir: Path
    ) -> None:
        self.db = db
        self.record_type = record_type
        self.id = record_id
        self.artifact_dir = artifact_dir
        self.data_dir = data_dir
        self._metrics: dict[str, Any] = {}
        self._fields: dict[str, Any] = {}
        self._points: list[dict[str, Any]] = []

    def _add_reasons(self, reasons: dict[str, str]) -> None:
        if reasons:
            self._metrics[NULL_REASONS] = {**self._metrics.get(NULL_REASONS, {}), **reasons}

    def set_metrics(self, metrics: dict[str, Any]) -> None:
        """Summary metrics (merged; a non-finite float becomes null, its reason under ``null_reasons``)."""
        reasons = null_reasons(metrics)
        self._metrics.update(json_safe(metrics))
        self._add_reasons(reasons)

    def add_series(self, name: str, points: Iterable[tuple[float, float]]) -> None:
        """Points ``(step, value)`` of metric series ``name`` (written in one batch, now; non-finite values are
        not stored, and counted under ``null_reasons``)."""
        rows, reasons = finite_point_rows(
            {"record_type": self.record_type, "record_id": self.id, "name": name[:64], "step": s, "value": v}
            for s, v in points
        )
        self._add_reasons(reasons)
        if rows:
            with self.db.write() as s:
                s.execute(insert(MetricPoint), rows)

    def set(self, **fields: Any) -> None:
        """Record columns to set at the end (e.g. ``plant``, ``runs``, ``kind``, ``dataset_id``)."""
        self._fields.update(json_safe(fields))

    def _finish(self, status: str, error: str | None) -> None:
        cls = RECORD_CLASSES[self.record_type]
        with self.db.write() as s:
            rec = s.get(cls, self.id)
            if rec is None:
                return
            if self._metrics:
                rec.metrics = {**(rec.metrics or {}), **self._metrics}
            for k, v in self._fields.items():
                setattr(rec, k, v)
            rec.status = status
            rec.error = error
            rec.finished_at = utcnow()


def kept_summary(artifact_dir: Path) -> str:
    """What an interrupted run leaves: the files written so far, or nothing (said so, never assumed)."""
    try:
        files = sum(1 for p in artifact_dir.rglob("*") if p.is_file())
    except OSError:
        files = 0
    if files:
        return f"partial results kept ({files} file(s) written before the interruption)"
    return "nothing was kept (no file had been written)"


def _stored_path(path: Path, data_dir: Path) -> str:
    path = path.resolve()
    return str(path.relative_to(data_dir)) if path.is_relative_to(data_dir) else str(path)


@contextmanager
def record(
    record_type: str,
    *,
    params: dict[str, Any],
    seed: int | None = None,
    name: str = "",
    tags: Iterable[str] = (),
    notes: str = "",
    data_dir: str | Path | None = None,
    database_url: str | None = None,
    artifact_dir: str | Path | None = None,
) -> Iterator[Recording]:
    """Record one CLI run of ``record_type`` (dataset, model, experiment, pipeline); see the module docstring."""
    if record_type not in RECORD_TYPES:
        raise ValueError(f"record_type: {record_type!r} is not one of {RECORD_TYPES}")
    from app.settings import Settings

    overrides: dict[str, Any] = {}
    if data_dir is not None:
        overrides["data_dir"] = Path(data_dir)
    if database_url is not None:
        overrides["database_url"] = database_url
    settings = Settings(**overrides)
    data = settings.resolved_data_dir
    data.mkdir(parents=True, exist_ok=True)
    db = Database(settings.db_url)
    try:
        if schema_status(db.engine) != "ok":
            ensure_schema(db.engine, migrate=True)
        cls = RECORD_CLASSES[record_type]
        now = utcnow()
        with db.write() as s:
            rec = cls(
                name=name,
                status="running",
                params=params,
                metrics={},
                tags=list(dict.fromkeys(tags)),
                notes=notes,
                seed=seed,
                software_version=__version__,
                code_revision=code_revision(),
                origin="cli",
                created_at=now,
                started_at=now,
            )
            s.add(rec)
            s.flush()
            rid = int(rec.id)
            art = (
                Path(artifact_dir)
                if artifact_dir is not None
                else settings.artifacts_dir / f"{record_type}s" / str(rid)
            )
            art.mkdir(parents=True, exist_ok=True)
            rec.artifact_dir = _stored_path(art, data)
        handle = Recording(db, record_type, rid, art, data)
        try:
            yield handle
        except KeyboardInterrupt:
            handle._finish("cancelled", f"interrupted (Ctrl-C); {kept_summary(art)}")
            raise
        except BaseException as exc:
            handle._finish("failed", f"{type(exc).__name__}: {exc}"[:2000])
            raise
        else:
            handle._finish("succeeded", None)
    finally:
        db.dispose()
