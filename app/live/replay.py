"""Replaying finished experiments from their stored time series.

The closed-loop runner writes one row per control step (``ExperimentResult.write_csv``; columns ``t, ref_u,
ref_v, u, v, p1_meas..v_meas, [true_p1..true_v], p_ref1..p_ref4, cost, plan_u_end, plan_v_end, step_time_ms,
deadline_miss``); the same columns in a Parquet file work too. A catalog lists finished experiments and where
their time series lie: :class:`ApiCatalog` asks the service's REST API for experiment records and their
``artifact_dir``; :class:`ArtifactCatalog` scans the artifacts folder (the fallback, and what tests use).
"""

from __future__ import annotations

import csv
import logging
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from core.state import INPUT_NAMES, STATE_NAMES

log = logging.getLogger(__name__)

#: File names tried, in order, inside an experiment's artifact folder.
TIMESERIES_NAMES = ("timeseries.parquet", "timeseries.csv", "experiment.csv", "result.csv")


@dataclass
class Timeseries:
    """A finished experiment's log. t (N,) s; x_meas (N, 8); x_true (N, 8) or None; ref (N, 2) rad; u (N, 4) kPa;
    plan_end (N, 2) rad or None (the predicted angles at the horizon's end); step_time_ms (N,) or None."""

    t: np.ndarray
    x_meas: np.ndarray
    x_true: np.ndarray | None
    ref: np.ndarray
    u: np.ndarray | None
    plan_end: np.ndarray | None
    step_time_ms: np.ndarray | None

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    def index_at(self, t: float) -> int:
        """Index of the last row at or before time ``t`` (s, absolute like ``self.t``)."""
        i = int(np.searchsorted(self.t, t, side="right")) - 1
        return min(max(i, 0), len(self.t) - 1)

    def frame(self, i: int) -> dict[str, Any]:
        """Row ``i`` as a live frame dict (the same keys the runner streams)."""
        x = self.x_meas[i]
        plan = [x[6:8].tolist(), self.plan_end[i].tolist()] if self.plan_end is not None else None
        err = float(
            np.linalg.norm(self.ref[i] - (self.x_true if self.x_true is not None else self.x_meas)[i, 6:8])
        )
        metrics: dict[str, float] = {"tracking_error": err}
        if self.step_time_ms is not None:
            metrics["step_time_ms"] = float(self.step_time_ms[i])
        return {
            "t": float(self.t[i]),
            "x_meas": x.tolist(),
            "x_true": None if self.x_true is None else self.x_true[i].tolist(),
            "ref": self.ref[i].tolist(),
            "u": None if self.u is None else self.u[i].tolist(),
            "plan": plan,
            "metrics": metrics,
        }


#: The runner's text columns (the planner kind per row): not drawn, not read as numbers.
TEXT_COLUMNS = frozenset({"planner"})


def _columns_from_file(path: Path) -> dict[str, np.ndarray]:
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        table = pq.read_table(path)
        return {
            name: np.asarray(table.column(name).to_numpy(), dtype=float)
            for name in table.column_names
            if name not in TEXT_COLUMNS
        }
    with path.open(newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        keep = [i for i, name in enumerate(header) if name not in TEXT_COLUMNS]
        rows = [
            [float(row[i]) if row[i] not in ("", "nan") else np.nan for i in keep] for row in reader if row
        ]
    data = np.array(rows, dtype=float).reshape(-1, len(keep))
    return {header[i]: data[:, j] for j, i in enumerate(keep)}


def _stack(cols: dict[str, np.ndarray], names: Iterable[str]) -> np.ndarray | None:
    names = list(names)
    if not all(n in cols for n in names):
        return None
    return np.column_stack([cols[n] for n in names])


def load_timeseries(path: str | Path) -> Timeseries:
    """Read a runner time series (CSV or Parquet). ValueError when the file lacks the needed columns."""
    path = Path(path)
    cols = _columns_from_file(path)
    x_meas = _stack(cols, (f"{n}_meas" for n in STATE_NAMES))
    if x_meas is None:
        x_meas = _stack(cols, STATE_NAMES)
    ref = _stack(cols, ("ref_u", "ref_v"))
    if "t" not in cols or x_meas is None or ref is None:
        raise ValueError(
            f"{path}: not a closed-loop time series (needs t, ref_u, ref_v and the state columns)"
        )
    order = np.argsort(cols["t"], kind="stable")
    pick = lambda a: None if a is None else a[order]  # noqa: E731
    return Timeseries(
        t=cols["t"][order],
        x_meas=x_meas[order],
        x_true=pick(_stack(cols, (f"true_{n}" for n in STATE_NAMES))),
        ref=ref[order],
        u=pick(_stack(cols, INPUT_NAMES)),
        plan_end=pick(_stack(cols, ("plan_u_end", "plan_v_end"))),
        step_time_ms=pick(cols.get("step_time_ms")),
    )


def find_timeseries(folder: Path) -> Path | None:
    """The time-series file inside an experiment's artifact folder, if any."""
    for name in TIMESERIES_NAMES:
        if (folder / name).is_file():
            return folder / name
    return None


@dataclass(frozen=True)
class ReplayEntry:
    """A finished experiment that can be replayed: a local file (``path``) or the service's artifact API
    (``record_url``, e.g. ``http://127.0.0.1:8000/api/v1/experiments/12``)."""

    experiment_id: str
    label: str
    path: Path | None = None
    record_url: str | None = None


class Catalog(Protocol):
    def list_finished(self) -> list[ReplayEntry]: ...

    def load(self, entry: ReplayEntry) -> Timeseries: ...


class ArtifactCatalog:
    """Finished experiments found by scanning ``root`` (the artifacts folder) for time-series files."""

    def __init__(self, root: Path, limit: int = 50, max_depth: int = 4) -> None:
        self.root = root
        self.limit = limit
        self.max_depth = max_depth

    def list_finished(self) -> list[ReplayEntry]:
        if not self.root.is_dir():
            return []
        found: set[Path] = set()
        for depth in range(1, self.max_depth + 1):
            for name in TIMESERIES_NAMES:
                found.update(self.root.glob("/".join(["*"] * (depth - 1) + [name])))
        # One entry per folder, the preferred file name first.
        by_folder: dict[Path, Path] = {}
        for p in sorted(found, key=lambda p: TIMESERIES_NAMES.index(p.name)):
            by_folder.setdefault(p.parent, p)
        paths = sorted(by_folder.values(), key=lambda p: p.stat().st_mtime, reverse=True)[: self.limit]
        entries = []
        for p in paths:
            rel = p.parent.relative_to(self.root).as_posix()
            rel = p.stem if rel == "." else rel
            entries.append(ReplayEntry(rel, rel, path=p))
        return entries

    def load(self, entry: ReplayEntry) -> Timeseries:
        if entry.path is None:
            raise ValueError(f"{entry.label}: no local time series")
        return load_timeseries(entry.path)


#: Record statuses whose time series can be replayed.
FINISHED = ("succeeded", "failed", "cancelled", "lost")


class ApiCatalog:
    """Finished experiments from the service's REST API: ``GET /api/v1/experiments`` lists the records, and
    ``GET /api/v1/experiments/{id}/artifacts`` + ``.../artifacts/timeseries.parquet`` (or ``.csv``) fetch the
    time series. Falls back to ``fallback`` (a folder scan) while the API does not answer."""

    def __init__(self, base_url: str, token: str | None = None, fallback: Catalog | None = None) -> None:
        self.base_url = base_url.rstrip("/")
        self.token = token
        self.fallback = fallback

    def _get(self, url: str) -> Any:
        import httpx

        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        r = httpx.get(url if url.startswith("http") else self.base_url + url, headers=headers, timeout=10.0)
        r.raise_for_status()
        return r

    def list_finished(self) -> list[ReplayEntry]:
        try:
            body = self._get("/api/v1/experiments?limit=50").json()
        except Exception as exc:  # the API may be down or starting: use the scan
            log.debug("experiment records unavailable (%s)", exc)
            return self.fallback.list_finished() if self.fallback else []
        items = body.get("items") if isinstance(body, dict) else None
        entries = []
        for rec in items if isinstance(items, list) else []:
            if not isinstance(rec, dict) or rec.get("status") not in FINISHED or "id" not in rec:
                continue
            rid = str(rec["id"])
            label = f"{rid} {rec.get('name') or ''} ({rec['status']})".replace("  ", " ")
            entries.append(ReplayEntry(rid, label, record_url=f"{self.base_url}/api/v1/experiments/{rid}"))
        return entries

    def load(self, entry: ReplayEntry) -> Timeseries:
        if entry.record_url is None:
            if self.fallback is None:
                raise ValueError(f"{entry.label}: nowhere to load it from")
            return self.fallback.load(entry)
        files = {f["name"]: f["url"] for f in self._get(f"{entry.record_url}/artifacts").json()}
        name = next((n for n in TIMESERIES_NAMES if n in files), None)
        if name is None:
            raise ValueError(f"experiment {entry.experiment_id} has no stored time series")
        data = self._get(files[name]).content
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / name
            path.write_bytes(data)
            return load_timeseries(path)
