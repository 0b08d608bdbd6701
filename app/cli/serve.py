"""``softmpc serve``: the lab (REST API, dashboard, live view) in one process."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer


def register(cli: typer.Typer) -> None:
    cli.command()(serve)


def serve(
    host: str | None = typer.Option(None, help="Bind address [env SOFTMPC_HOST, default 127.0.0.1]"),
    port: int | None = typer.Option(
        None, help="REST API and dashboard port [env SOFTMPC_PORT, default 8000]"
    ),
    viser_port: int | None = typer.Option(
        None, help="Live 3D view port [env SOFTMPC_VISER_PORT, default 8080]"
    ),
    data_dir: Path | None = typer.Option(
        None, help="Database and artifacts [env SOFTMPC_DATA_DIR, default ./var]"
    ),
    foxglove_port: int | None = typer.Option(
        None,
        help="Also stream the live view to Foxglove on this WebSocket port (0: any free port) "
        "[env SOFTMPC_FOXGLOVE_PORT, default off; docs/live-view.md]",
    ),
) -> None:
    """Start the lab: REST API and dashboard, the job supervisor and the live view. Ctrl-C stops it cleanly."""
    import uvicorn
    from pydantic import ValidationError

    from app.cli.common import fail
    from app.main import create_app
    from app.settings import Settings

    overrides: dict[str, Any] = {
        k: v
        for k, v in {
            "host": host,
            "port": port,
            "viser_port": viser_port,
            "data_dir": data_dir,
            "foxglove_port": foxglove_port,
        }.items()
        if v is not None
    }
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        err = exc.errors()[0]
        fail(f"{'.'.join(str(p) for p in err['loc']) or 'settings'}: {err['msg']}")
    settings.resolved_data_dir.mkdir(parents=True, exist_ok=True)
    # One process, one viser server: no --reload, no multiple workers (platform.md).
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level="info")
