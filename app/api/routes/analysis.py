"""Experiment analysis: time series downloads and Table 2 comparisons of any set of experiments."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import Query, Response
from fastapi.responses import FileResponse

from app.api.deps import ReadSessionDep, SettingsDep
from app.api.errors import ApiError, api_router
from app.api.routes.records import artifact_root, get_record
from app.api.schemas import Compare, IdPath

router = api_router(tags=["experiments"])
TABLE2_COLUMNS = ["experiment_id", "name", "model", "itae", "mean_error", "median_error", "execution_time_s"]
MAX_JSON_ROWS = 200_000


def _timeseries_file(session: Any, settings: Any, experiment_id: int) -> Any:
    rec = get_record(session, "experiment", experiment_id)
    root = artifact_root(settings, rec)
    path = root / "timeseries.parquet" if root is not None else None
    if path is None or not path.is_file():
        raise ApiError(404, f"experiment {experiment_id} has no time series (status {rec.status})")
    return path


@router.get(
    "/experiments/{experiment_id}/timeseries",
    summary="The experiment's time series (one row per control step)",
    responses={
        200: {
            "content": {
                "application/json": {"schema": {"type": "object", "additionalProperties": {"type": "array"}}},
                "text/csv": {},
                "application/vnd.apache.parquet": {},
            }
        }
    },
)
def timeseries(
    experiment_id: IdPath,
    session: ReadSessionDep,
    settings: SettingsDep,
    format: Annotated[Literal["json", "csv", "parquet"], Query(description="Response format")] = "json",
) -> Response:
    path = _timeseries_file(session, settings, experiment_id)
    if format == "parquet":
        return FileResponse(path, media_type="application/vnd.apache.parquet",
                            filename=f"experiment-{experiment_id}.parquet")  # fmt: skip
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    if format == "csv":
        import io

        buf = io.BytesIO()
        pacsv.write_csv(table, buf)
        return Response(buf.getvalue(), media_type="text/csv",
                        headers={"Content-Disposition": f'attachment; filename="experiment-{experiment_id}.csv"'})  # fmt: skip
    if table.num_rows > MAX_JSON_ROWS:
        raise ApiError(413, f"{table.num_rows} rows: ask for format=csv or parquet", field="query.format")
    import json
    import math

    cols = {name: [None if isinstance(v, float) and not math.isfinite(v) else v for v in table.column(name).to_pylist()]
            for name in table.column_names}  # fmt: skip
    return Response(json.dumps(cols), media_type="application/json")


def _model_label(session: Any, rec: Any) -> str:
    if rec.model_id is None:
        return "analytical"
    from app.db.models import Model

    m = session.get(Model, rec.model_id)
    if m is None:
        return f"model {rec.model_id} (deleted)"
    label = {"surrogate": "N_sim", "error": "N_sim + N_err"}.get(m.kind, m.kind)
    return f"{label} (model {m.id}{', ' + m.name if m.name else ''})"


def _num(metrics: dict[str, Any], *names: str, scale: float = 1.0) -> float | None:
    for n in names:
        v = metrics.get(n)
        if isinstance(v, int | float):
            return float(v) * scale
    return None


@router.get("/compare", response_model=Compare, summary="Table 2's layout for any set of experiments")
def compare(
    session: ReadSessionDep,
    experiments: Annotated[
        str,
        Query(
            max_length=2000,
            pattern=r"^\d{1,18}(,\d{1,18}){0,99}$",
            description="Comma-separated experiment ids",
        ),
    ],
) -> dict[str, Any]:
    """One row per experiment: ITAE, mean and median tracking error (rad), controller execution time (s)."""
    ids = list(dict.fromkeys(int(x) for x in experiments.split(",")))
    rows = []
    for i in ids:
        rec = get_record(session, "experiment", i)
        m = rec.metrics or {}
        rows.append(
            {
                "experiment_id": rec.id,
                "name": rec.name,
                "model": _model_label(session, rec),
                "itae": _num(m, "itae"),
                "mean_error": _num(m, "mean_error"),
                "median_error": _num(m, "median_error"),
                "execution_time_s": _num(m, "step_time_ms_median", scale=1e-3),
            }
        )
    return {"columns": TABLE2_COLUMNS, "rows": rows}
