"""The routes every record type shares: list, item, PATCH (labels), DELETE, artifacts, metrics.

Artifacts are addressed by record id and a name from the record's own listing; the record's directory is
resolved and must lie inside the data directory, and a requested name must be one the listing returned (so
``..``, absolute paths, backslashes and symlinks never reach the filesystem).
"""

from __future__ import annotations

import io
import os
import shutil
import tarfile
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Query, Response
from fastapi.responses import FileResponse, StreamingResponse
from sqlalchemy import delete, func, select, text
from sqlalchemy.orm import Session

import app.api.search as search
from app.api.deps import DbDep, ReadSessionDep, SettingsDep
from app.api.errors import ApiError, api_router
from app.api.schemas import (
    ArtifactFile,
    DatasetPublic,
    ExperimentPublic,
    IdPath,
    MetricSeries,
    ModelPublic,
    Page,
    PipelinePublic,
    RecordMetrics,
    RecordPatch,
    RecordPublic,
    Status,
    Tag,
)
from app.db.base import json_safe
from app.db.engine import NATURAL
from app.db.models import ACTIVE, RECORD_CLASSES, Dataset, Experiment, MetricPoint, Model, Pipeline
from app.settings import Settings

API = "/api/v1"
PUBLIC: dict[str, type[RecordPublic]] = {
    "dataset": DatasetPublic,
    "model": ModelPublic,
    "experiment": ExperimentPublic,
    "pipeline": PipelinePublic,
}
EXTRA_FIELDS = {
    "dataset": ("plant", "runs", "duration_s", "content_hash"),
    "model": ("kind", "dataset_id", "base_model_id"),
    "experiment": ("plant", "model_id"),
    "pipeline": ("preset",),
}
#: ``field`` or ``-field`` (descending); ``metrics.<name>`` sorts by a summary metric over all pages, records
#: without that metric last in either direction.
SORT_PATTERN = r"^-?(created_at|id|name|status|metrics\.[A-Za-z][A-Za-z0-9_]{0,63})$"
SORT_HELP = "created_at, id, name, status or metrics.<name> (e.g. metrics.itae); '-' first for descending"


def sort_clauses(cls: Any, sort: str) -> list[Any]:
    """ORDER BY clauses for ``sort`` (validated by :data:`SORT_PATTERN`), the newest id breaking ties."""
    desc = sort.startswith("-")
    field = sort.lstrip("-")
    if field.startswith("metrics."):
        col: Any = func.json_extract(cls.metrics, f"$.{field.removeprefix('metrics.')}")
        clauses = [col.is_(None), col.desc() if desc else col.asc()]
    else:
        col = getattr(cls, field)
        if field == "name":
            col = col.collate(NATURAL)  # "run 9" before "run 10"
        clauses = [col.desc() if desc else col.asc()]
    return [*clauses, cls.id.desc()]


MAX_ARTIFACTS = 2000


def to_public(rec: Any, session: Session | None = None) -> dict[str, Any]:
    rt = rec.record_type
    base = f"{API}/{rt}s/{rec.id}"
    out: dict[str, Any] = {
        "id": rec.id,
        "type": rt,
        "name": rec.name,
        "status": rec.status,
        "params": json_safe(rec.params or {}),
        "metrics": json_safe(rec.metrics or {}),
        "tags": rec.tags or [],
        "notes": rec.notes or "",
        "created_at": rec.created_at,
        "started_at": rec.started_at,
        "finished_at": rec.finished_at,
        "seed": rec.seed,
        "software_version": rec.software_version or "",
        "code_revision": rec.code_revision or "",
        "origin": rec.origin or "api",
        "error": rec.error,
        "job_id": rec.job_id,
        "pipeline_id": getattr(rec, "pipeline_id", None),
        "artifact_dir": rec.artifact_dir,
        "links": {"self": base, "artifacts": f"{base}/artifacts", "metrics": f"{base}/metrics"},
    }
    if rec.job_id is not None:
        out["links"]["job"] = f"{API}/jobs/{rec.job_id}"
    for f in EXTRA_FIELDS[rt]:
        out[f] = getattr(rec, f)
    if rt == "pipeline" and session is not None:
        out["children"] = {
            f"{t}s": list(
                session.scalars(select(RECORD_CLASSES[t].id).where(RECORD_CLASSES[t].pipeline_id == rec.id))
            )
            for t in ("dataset", "model", "experiment")
        }
    return out


def get_record(session: Session, record_type: str, record_id: int) -> Any:
    rec = session.get(RECORD_CLASSES[record_type], record_id)
    if rec is None:
        raise ApiError(404, f"{record_type} {record_id} not found")
    return rec


def artifact_root(settings: Settings, rec: Any) -> Path | None:
    """The record's artifact directory, resolved, if it exists inside the data directory; else None."""
    if not rec.artifact_dir:
        return None
    data = settings.resolved_data_dir
    root = (data / rec.artifact_dir).resolve()
    if not root.is_relative_to(data) or not root.is_dir():
        return None
    return root


def list_artifacts(root: Path) -> list[tuple[str, Path, int]]:
    """(name, path, size) of the regular files under ``root`` (no symlinks followed, none outside root)."""
    out: list[tuple[str, Path, int]] = []
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        dirnames[:] = sorted(d for d in dirnames if not (Path(dirpath) / d).is_symlink())
        for fn in sorted(filenames):
            p = Path(dirpath) / fn
            if p.is_symlink() or not p.is_file():
                continue
            if not p.resolve().is_relative_to(root):
                continue
            out.append((p.relative_to(root).as_posix(), p, p.stat().st_size))
            if len(out) >= MAX_ARTIFACTS:
                return out
    return out


def metric_series(session: Session, record_type: str, record_id: int) -> list[dict[str, Any]]:
    rows = session.execute(
        select(MetricPoint.name, MetricPoint.step, MetricPoint.value)
        .where(MetricPoint.record_type == record_type, MetricPoint.record_id == record_id)
        .order_by(MetricPoint.name, MetricPoint.step, MetricPoint.id)
    ).all()
    series: dict[str, dict[str, Any]] = {}
    for name, step, value in rows:
        s = series.setdefault(name, {"name": name, "step": [], "value": []})
        s["step"].append(step)
        s["value"].append(value)
    return list(series.values())


class _Chunks(io.RawIOBase):
    """A write-only file that hands out what was written so far (to stream a tar.gz as it is made)."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []

    def writable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        self.parts.append(bytes(b))
        return len(b)

    def take(self) -> Iterator[bytes]:
        parts, self.parts = self.parts, []
        if parts:
            yield b"".join(parts)


def make_record_router(record_type: str) -> APIRouter:
    """GET list, GET item, PATCH, DELETE, artifacts and metrics for ``record_type``."""
    cls = RECORD_CLASSES[record_type]
    public = PUBLIC[record_type]
    plural = f"{record_type}s"
    router = api_router(prefix=f"/{plural}", tags=[plural])

    @router.get("", response_model=Page[public], summary=f"List {plural}")  # type: ignore[valid-type]
    def list_records(
        session: ReadSessionDep,
        status: Annotated[Status | None, Query(description="Only records with this status")] = None,
        tag: Annotated[Tag | None, Query(description="Only records carrying this tag")] = None,
        sort: Annotated[
            str, Query(pattern=SORT_PATTERN, max_length=80, description=SORT_HELP)
        ] = "-created_at",
        limit: Annotated[int, Query(ge=1, le=500)] = 50,
        offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0,
        filter_: Annotated[
            str | None, Query(alias="filter", max_length=2000, description=search.FILTER_HELP)
        ] = None,
        order_by: Annotated[str | None, Query(max_length=400, description=search.ORDER_HELP)] = None,
    ) -> dict[str, Any]:
        q = select(cls)
        if filter_:  # the runs table's search (app/api/search.py): bound parameters only
            q = q.where(*search.where(session, cls, filter_))
        if status is not None:
            q = q.where(cls.status == status)
        if tag is not None:
            q = q.where(
                text(f"EXISTS (SELECT 1 FROM json_each({cls.__tablename__}.tags) AS t WHERE t.value = :tag)")
            ).params(tag=tag)
        total = session.scalar(select(func.count()).select_from(q.subquery())) or 0
        q = q.order_by(*(search.order(session, cls, order_by) if order_by else []), *sort_clauses(cls, sort))
        items = session.scalars(q.limit(limit).offset(offset)).all()
        return {
            "items": [to_public(r, session) for r in items],
            "total": total,
            "limit": limit,
            "offset": offset,
        }

    @router.get("/{record_id}", response_model=public, summary=f"One {record_type}")
    def get_one(record_id: IdPath, session: ReadSessionDep) -> dict[str, Any]:
        return to_public(get_record(session, record_type, record_id), session)

    @router.patch(
        "/{record_id}", response_model=public, summary=f"Change a {record_type}'s name, tags, notes"
    )
    def patch(record_id: IdPath, body: RecordPatch, db: DbDep) -> dict[str, Any]:
        with db.write() as session:
            rec = get_record(session, record_type, record_id)
            if body.name is not None:
                rec.name = body.name
            if body.tags is not None:
                rec.tags = list(dict.fromkeys(body.tags))
            if body.notes is not None:
                rec.notes = body.notes
            session.flush()
            return to_public(rec, session)

    @router.delete("/{record_id}", status_code=204, summary=f"Delete a {record_type} and its artifacts")
    def remove(record_id: IdPath, db: DbDep, settings: SettingsDep) -> Response:
        with db.write() as session:
            rec = get_record(session, record_type, record_id)
            if rec.status in ACTIVE:
                raise ApiError(409, f"{record_type} {record_id} is {rec.status}: cancel its job first")
            root = artifact_root(settings, rec)
            session.execute(
                delete(MetricPoint).where(
                    MetricPoint.record_type == record_type, MetricPoint.record_id == record_id
                )
            )
            session.delete(rec)
        # Only directories the service made (under <data>/artifacts) are removed; a CLI run's output stays.
        if root is not None and root.is_relative_to(settings.artifacts_dir):
            shutil.rmtree(root, ignore_errors=True)
        return Response(status_code=204)

    @router.get("/{record_id}/artifacts", response_model=list[ArtifactFile], summary="List artifact files")
    def artifacts(record_id: IdPath, session: ReadSessionDep, settings: SettingsDep) -> list[dict[str, Any]]:
        rec = get_record(session, record_type, record_id)
        root = artifact_root(settings, rec)
        if root is None:
            return []
        base = f"{API}/{plural}/{record_id}/artifacts"
        return [{"name": n, "size": size, "url": f"{base}/{n}"} for n, _p, size in list_artifacts(root)]

    @router.get(
        "/{record_id}/artifacts/{name:path}",
        summary="Download one artifact file (by a name from the listing)",
        response_class=FileResponse,
        responses={200: {"content": {"application/octet-stream": {}}}},
    )
    def artifact(
        record_id: IdPath, name: str, session: ReadSessionDep, settings: SettingsDep
    ) -> FileResponse:
        rec = get_record(session, record_type, record_id)
        root = artifact_root(settings, rec)
        if root is None:
            raise ApiError(404, f"{record_type} {record_id} has no artifacts in the data directory")
        if "\\" in name or name.startswith("/") or any(p in ("..", ".", "") for p in name.split("/")):
            raise ApiError(400, "must be a file name from the artifact listing", field="name")
        files = {n: p for n, p, _s in list_artifacts(root)}
        path = files.get(name)
        if path is None:
            raise ApiError(404, f"no artifact {name!r} in {record_type} {record_id}", field="name")
        return FileResponse(path, filename=Path(name).name, media_type="application/octet-stream")

    @router.get(
        "/{record_id}/archive",
        summary="All artifact files as one .tar.gz (e.g. a model bundle)",
        response_class=StreamingResponse,
        responses={200: {"content": {"application/gzip": {}}}},
    )
    def archive(record_id: IdPath, session: ReadSessionDep, settings: SettingsDep) -> StreamingResponse:
        rec = get_record(session, record_type, record_id)
        root = artifact_root(settings, rec)
        if root is None:
            raise ApiError(404, f"{record_type} {record_id} has no artifacts in the data directory")
        files = list_artifacts(root)
        name = f"{record_type}-{record_id}"

        def stream() -> Iterator[bytes]:
            buf = _Chunks()
            with tarfile.open(fileobj=buf, mode="w:gz") as tar:
                for rel, path, _size in files:
                    tar.add(path, arcname=f"{name}/{rel}", recursive=False)
                    yield from buf.take()
            yield from buf.take()

        return StreamingResponse(stream(), media_type="application/gzip",
                                 headers={"Content-Disposition": f'attachment; filename="{name}.tar.gz"'})  # fmt: skip

    @router.get(
        "/{record_id}/metrics", response_model=RecordMetrics, summary="Summary metrics and metric series"
    )
    def metrics(record_id: IdPath, session: ReadSessionDep) -> dict[str, Any]:
        rec = get_record(session, record_type, record_id)
        return {
            "id": rec.id,
            "type": record_type,
            "metrics": json_safe(rec.metrics or {}),
            "series": [MetricSeries(**s) for s in metric_series(session, record_type, record_id)],
        }

    return router


__all__ = ["Dataset", "Experiment", "Model", "Pipeline", "make_record_router"]
