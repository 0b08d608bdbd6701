"""The experiment page's model-error plot (issue 17, web/static/js/model_error.js) in a real browser against a real
``softmpc serve``: a finished run with model swaps shows the one-step and horizon-end errors with a marker per swap;
a run without the model-error columns says so.

The runs are real closed loops (NEMPC on a test plant, two hot swaps through ``RunControl`` at set rows), recorded
as the CLI records an experiment (``app.db.recording.record``) with the time series the experiment job writes.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from tests.browser.conftest import Service, Watched, wait_ready

pytestmark = pytest.mark.browser

#: Rows (0.02 s each) at which the run's model is swapped: the swaps take effect from the next row on.
SWAP_ROWS = (40, 70)


def _closed_loop() -> Any:
    """2 s of NEMPC on the relaxing test plant; at each of SWAP_ROWS a model of another gain is hot-swapped."""
    from core.control import NEMPC, NEMPCConfig
    from core.experiments.control import RunControl
    from core.experiments.references import StepReference
    from core.experiments.runner import run_closed_loop
    from tests.experiments.conftest import RelaxModel, RelaxPlant

    control = RunControl()
    model = RelaxModel(gain=0.003)
    rows = [0]

    def sink(*_: Any) -> None:
        rows[0] += 1
        if rows[0] in SWAP_ROWS:
            control.swap_model(RelaxModel(gain=0.003 + 0.0005 * rows[0] / 40), label=f"test {rows[0]}")

    control.add_row_sink(sink)
    cfg = NEMPCConfig(population=32, horizon=4, dt=0.02, control_dt=0.02, seed=3)
    ctrl = control.wrap(NEMPC(model, cfg), model=model)
    return run_closed_loop(RelaxPlant(gain=0.004), ctrl, StepReference([[0.3, -0.2], [-0.2, 0.3]], hold_s=1.0),
                           duration_s=2.0, control_dt=0.02, control=control)  # fmt: skip


def _record(svc: Service, result: Any, *, drop: tuple[str, ...] = (), name: str) -> int:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from app.db.recording import record

    cols = {k: v for k, v in result.columns().items() if k not in drop}
    metrics = {k: float(v) for k, v in result.metrics.items()}
    with record("experiment", params={"plant": "rig"}, seed=0, data_dir=svc.data_dir, name=name) as rec:
        pq.write_table(pa.table(cols), rec.artifact_dir / "timeseries.parquet")
        meta = {"metrics": metrics, "meta": {"events": result.meta.get("events", [])}}
        (rec.artifact_dir / "result.json").write_text(json.dumps(meta, default=str))
        rec.set(plant="rig")
        rec.set_metrics(metrics)
    return int(rec.id)


@pytest.fixture(scope="module")
def run() -> Any:
    return _closed_loop()


def test_a_run_with_model_swaps_shows_the_model_error_plot_with_a_marker_per_swap(
    service: Service, page: Watched, run: Any
) -> None:
    mv = run.model_version
    swaps = np.flatnonzero(np.diff(mv)) + 1
    assert [int(mv[i]) for i in swaps] == [1, 2]  # the two swaps, each from the row after its request
    assert np.isfinite(run.columns()["model_error_1"]).sum() > 50
    eid = _record(service, run, name="with swaps")
    pg = page.page
    pg.goto(f"/experiments/{eid}")
    wait_ready(pg)
    plot = pg.locator("#model-error .plot")
    plot.wait_for(timeout=60_000)
    assert "2 model swaps" in plot.locator("h3").inner_text()
    marks = plot.locator(".plot-markers li")
    assert marks.count() == 2
    at = [float(marks.nth(i).get_attribute("data-x") or "nan") for i in range(2)]
    assert at == pytest.approx([float(run.t[i]) for i in swaps])
    assert "model v1" in marks.nth(0).inner_text() and "model v2" in marks.nth(1).inner_text()
    assert plot.locator("canvas").count() >= 1  # uPlot drew the chart
    assert pg.locator("#model-error").get_by_text("Not recorded for this run.").count() == 0
    assert page.problems() == []


def test_a_run_without_the_model_error_columns_says_not_recorded(
    service: Service, page: Watched, run: Any
) -> None:
    eid = _record(service, run, drop=("model_error_1", "model_error_h"), name="without model error")
    pg = page.page
    pg.goto(f"/experiments/{eid}")
    wait_ready(pg)
    pg.locator("#model-error").get_by_text("Not recorded for this run.").wait_for(timeout=60_000)
    assert pg.locator("#model-error .plot").count() == 0
    assert page.problems() == []
