"""``softmpc export``: recorded experiments in other tools' formats (MCAP for Foxglove and PlotJuggler)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from app.cli.common import fail

export_app = typer.Typer(
    help="Export records for other tools (MCAP: Foxglove, PlotJuggler).", no_args_is_help=True
)


def register(cli: typer.Typer) -> None:
    cli.add_typer(export_app, name="export")


def _record_source(record_id: int, data_dir: Path | None) -> tuple[Path, Any, dict[str, Any]]:
    """(artifact directory, started_at, summary metrics) of experiment ``record_id`` in the records database."""
    from app.db.engine import Database
    from app.db.models import Experiment
    from app.settings import Settings

    settings = Settings(data_dir=data_dir) if data_dir is not None else Settings()
    data = settings.resolved_data_dir
    if settings.database_url is None and not (data / "softmpc.db").is_file():
        fail(f"--experiment: no records database in {data} (--data-dir)")
    db = Database(settings.db_url)
    try:
        with db.read() as s:
            rec = s.get(Experiment, record_id)
            if rec is None:
                fail(f"--experiment: experiment {record_id} not found in {settings.db_url}")
            art, started, status, metrics = rec.artifact_dir, rec.started_at, rec.status, rec.metrics or {}
    finally:
        db.dispose()
    if not art:
        fail(f"--experiment: experiment {record_id} has no artifact directory (status {status})")
    root = Path(art) if Path(art).is_absolute() else data / art
    return root, started, metrics


@export_app.command("mcap")
def mcap_cmd(
    experiment: str = typer.Option(
        ...,
        "--experiment",
        help="An experiment id from the records database, or a directory: an experiment's artifacts, a "
        "reproduce output folder or a fanned-out one (all its experiments).",
    ),
    out: Path = typer.Option(..., "--out", help="The .mcap file to write."),
    wall_clock: bool = typer.Option(
        False,
        "--wall-clock",
        help="Log times in Unix time from the record's start (by id) instead of from 0.",
    ),
    data_dir: Path | None = typer.Option(
        None, "--data-dir", help="records database and artifacts [env SOFTMPC_DATA_DIR, default ./var]"
    ),
) -> None:
    """Write one MCAP file (JSON messages, Foxglove schemas); print a JSON line: topics and message counts."""
    from core.data.mcap import ExportError, prepare_export, write_mcap

    path = Path(experiment)
    started, metrics = None, None
    if path.is_dir():
        source = str(path)
    elif experiment.isdigit():
        path, started, metrics = _record_source(int(experiment), data_dir)
        source = f"experiment {experiment}"
        if not path.is_dir():
            fail(f"--experiment: experiment {experiment}'s artifact directory {path} does not exist")
    else:
        fail(f"--experiment: {experiment!r} is neither an experiment id nor a directory")
    if out.is_dir():
        fail(f"--out: {out} is a directory, not a file")
    try:
        plan = prepare_export(
            path, source=source, started_at=started, wall_clock=wall_clock, record_metrics=metrics
        )
        stats = write_mcap(plan.experiments, out, epoch_ns=plan.epoch_ns, metadata=plan.metadata)
    except ExportError as exc:
        fail(f"--experiment: {exc}")
    typer.echo(
        json.dumps(
            {
                "out": str(out),
                "bytes": out.stat().st_size,
                "experiments": [e.name for e in plan.experiments],
                "epoch_ns": plan.epoch_ns,
                "topics": {t: {"messages": s.count, "start_ns": s.start_ns, "end_ns": s.end_ns}
                           for t, s in stats.items()},
            }
        )
    )  # fmt: skip
