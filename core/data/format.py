"""The dataset format (schema version 1).

A dataset is a directory::

    DIR/metadata.json           schema_version, plant (kind and every parameter), signal spec, seed, units,
                                rates, code revision, runs (name, samples, duration), sha256 of each run file
    DIR/runs/run_000.parquet    one row per sample on the uniform grid (dt = metadata["dt"], 1 ms by default)

Columns of a run file: ``t`` (s), ``p_ref1..p_ref4`` (kPa, the command in effect), ``p1..p4, du, dv, u, v``
(the state as the sensors report it, resampled to the grid), and where the plant has a ground truth
``true_p1 .. true_v``. Views at other rates (the 50 Hz training view) are taken with :meth:`Dataset.at_rate`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from core.state import INPUT_NAMES, INPUT_UNITS, STATE_NAMES, STATE_UNITS

SCHEMA_VERSION = 1
TRUE_NAMES = tuple(f"true_{n}" for n in STATE_NAMES)


@dataclass
class Run:
    """One run on a uniform grid.

    t: (N,) s; u: (N, 4) kPa command in effect at t; x: (N, 8) measured state; x_true: (N, 8) or None.
    """

    t: np.ndarray
    u: np.ndarray
    x: np.ndarray
    x_true: np.ndarray | None = None
    name: str = "run"

    def __post_init__(self) -> None:
        n = len(self.t)
        if self.u.shape != (n, 4) or self.x.shape != (n, 8):
            raise ValueError(f"run {self.name}: shapes t {self.t.shape}, u {self.u.shape}, x {self.x.shape}")
        if self.x_true is not None and self.x_true.shape != (n, 8):
            raise ValueError(f"run {self.name}: x_true shape {self.x_true.shape}")

    @property
    def dt(self) -> float:
        """Grid step (s)."""
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0

    def at_rate(self, dt: float) -> Run:
        """Every k-th sample, k = round(dt / self.dt) (e.g. 1 ms → 0.02 s takes every 20th)."""
        k = max(1, round(dt / self.dt)) if self.dt > 0 else 1
        xt = None if self.x_true is None else self.x_true[::k]
        return Run(self.t[::k], self.u[::k], self.x[::k], xt, self.name)

    def to_table(self) -> pa.Table:
        cols: dict[str, np.ndarray] = {"t": self.t}
        cols.update({n: self.u[:, i] for i, n in enumerate(INPUT_NAMES)})
        cols.update({n: self.x[:, i] for i, n in enumerate(STATE_NAMES)})
        if self.x_true is not None:
            cols.update({n: self.x_true[:, i] for i, n in enumerate(TRUE_NAMES)})
        return pa.table(cols)

    @classmethod
    def from_table(cls, table: pa.Table, name: str = "run") -> Run:
        cols = set(table.column_names)

        def stack(names: tuple[str, ...]) -> np.ndarray:
            return np.stack([table.column(n).to_numpy() for n in names], axis=1).astype(np.float64)

        xt = stack(TRUE_NAMES) if set(TRUE_NAMES) <= cols else None
        return cls(
            table.column("t").to_numpy().astype(np.float64), stack(INPUT_NAMES), stack(STATE_NAMES), xt, name
        )


@dataclass
class Dataset:
    """Runs plus metadata (see the module docstring for the metadata keys)."""

    runs: list[Run]
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def dt(self) -> float:
        return self.runs[0].dt if self.runs else float(self.metadata.get("dt", 1e-3))

    def at_rate(self, dt: float) -> Dataset:
        """The same runs decimated to step ``dt`` (s)."""
        meta = dict(self.metadata)
        meta["view_dt"] = dt
        return Dataset([r.at_rate(dt) for r in self.runs], meta)

    @property
    def n_samples(self) -> int:
        return sum(len(r.t) for r in self.runs)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_dataset(ds: Dataset, out: str | Path) -> Path:
    """Write ``ds`` to directory ``out`` (created). Returns the directory."""
    out = Path(out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    runs_meta = []
    for i, run in enumerate(ds.runs):
        path = out / "runs" / f"run_{i:03d}.parquet"
        pq.write_table(run.to_table(), path, compression="zstd")
        runs_meta.append(
            {
                "name": run.name,
                "file": f"runs/{path.name}",
                "samples": len(run.t),
                "duration_s": float(run.t[-1] - run.t[0]) if len(run.t) else 0.0,
                "sha256": _sha256(path),
            }
        )
    meta = {
        "schema_version": SCHEMA_VERSION,
        "state_names": list(STATE_NAMES),
        "state_units": list(STATE_UNITS),
        "input_names": list(INPUT_NAMES),
        "input_units": list(INPUT_UNITS),
        "dt": ds.dt,
        **{k: v for k, v in ds.metadata.items() if k not in ("runs", "schema_version")},
        "runs": runs_meta,
    }
    meta["hash"] = hashlib.sha256("".join(str(r["sha256"]) for r in runs_meta).encode()).hexdigest()
    (out / "metadata.json").write_text(json.dumps(meta, indent=2, default=_json_default))
    return out


def _json_default(o: object) -> object:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def load_dataset(path: str | Path) -> Dataset:
    """Read a dataset directory written by :func:`save_dataset`."""
    path = Path(path)
    meta_path = path / "metadata.json"
    if not meta_path.is_file():
        raise FileNotFoundError(f"not a dataset (no metadata.json): {path}")
    meta = json.loads(meta_path.read_text())
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise ValueError(f"dataset schema_version {meta.get('schema_version')} != {SCHEMA_VERSION}: {path}")
    runs = [Run.from_table(pq.read_table(path / r["file"]), r["name"]) for r in meta["runs"]]
    return Dataset(runs, meta)
