"""Experiment exports: ``GET /experiments/{id}/mcap``, the run as one MCAP file for Foxglove and PlotJuggler.

The file is built from the experiment's artifacts (:mod:`core.data.mcap`) and streamed as it is written: chunk
by chunk, never held whole.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Query
from fastapi.responses import StreamingResponse

from app.api.deps import ReadSessionDep, SettingsDep
from app.api.errors import ApiError, api_router
from app.api.routes.records import artifact_root, get_record
from app.api.schemas import IdPath

router = api_router(tags=["experiments"])


@router.get(
    "/experiments/{experiment_id}/mcap",
    summary="The experiment as an MCAP file (Foxglove, PlotJuggler): state, command, reference, plan, timing",
    response_class=StreamingResponse,
    responses={200: {"content": {"application/octet-stream": {}}}},
)
def experiment_mcap(
    experiment_id: IdPath,
    session: ReadSessionDep,
    settings: SettingsDep,
    wall_clock: Annotated[
        bool, Query(description="Log times in Unix time from the run's start instead of from 0")
    ] = False,
) -> StreamingResponse:
    from core.data.mcap import TIMESERIES_FILES, ExportError, iter_mcap, prepare_export

    rec = get_record(session, "experiment", experiment_id)
    root = artifact_root(settings, rec)
    if root is None or not any((root / f).is_file() for f in TIMESERIES_FILES):
        raise ApiError(404, f"experiment {experiment_id} has no time series (status {rec.status})")
    if wall_clock and rec.started_at is None:
        raise ApiError(422, f"experiment {experiment_id} has no recorded start time", field="wall_clock")
    try:
        plan = prepare_export(
            root,
            source=f"experiment {experiment_id}",
            started_at=rec.started_at,
            wall_clock=wall_clock,
            record_metrics=rec.metrics,
        )
    except ExportError as exc:  # artifacts present but unreadable
        raise ApiError(409, f"experiment {experiment_id} cannot be exported: {exc}") from exc
    name = f"experiment-{experiment_id}.mcap"
    return StreamingResponse(
        iter_mcap(plan.experiments, epoch_ns=plan.epoch_ns, metadata=plan.metadata),
        media_type="application/octet-stream",
        headers={"Content-Disposition": f'attachment; filename="{name}"'},
    )
