"""The sweeps and batches pages in a real browser against a real ``softmpc serve``.

A finished sweep and batch are written into the service's database and data directory exactly as
app/jobs/sweep.py and app/jobs/batch.py write them (a real sweep runs in tests/ray/test_scale_api.py)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from tests.browser.conftest import Service, Watched, wait_ready

pytestmark = pytest.mark.browser

#: (hyper-parameters, objective or None for a trial ASHA stopped, status)
TRIALS: list[tuple[dict[str, Any], float | None, str]] = [
    ({"hidden": 16, "depth": 1, "lr": 1e-3, "dropout": 0.1, "curriculum": "flat"}, 0.30, "succeeded"),
    ({"hidden": 32, "depth": 2, "lr": 3e-3, "dropout": 0.2, "curriculum": "ramp"}, 0.12, "succeeded"),
    ({"hidden": 64, "depth": 1, "lr": 6e-4, "dropout": 0.0, "curriculum": "steep"}, 0.21, "succeeded"),
    ({"hidden": 16, "depth": 2, "lr": 4e-3, "dropout": 0.3, "curriculum": "flat"}, None, "cancelled"),
]


def _seed(svc: Service) -> tuple[int, list[int], int, dict[str, Any]]:
    """A succeeded sweep (4 trial models, the second one best) and a succeeded batch (2 seeds × 2 instances).
    Jobs are inserted as succeeded, never queued, so the service's supervisor leaves them alone."""
    from app.db.base import json_safe, utcnow
    from app.db.engine import Database
    from app.db.models import Job, Model
    from core.experiments.batch import aggregate

    db = Database(f"sqlite:///{svc.data_dir / 'softmpc.db'}")
    try:
        with db.write() as s:
            job = Job(kind="sweep", status="succeeded", params={"dataset_id": 1, "trials": 4, "seed": 0},
                      progress=1.0, created_at=utcnow(), finished_at=utcnow())  # fmt: skip
            s.add(job)
            s.flush()
            ids = []
            for i, (cfg, obj, status) in enumerate(TRIALS):
                tags = ["sweep", f"sweep-job-{job.id}", "trial"] + (["best"] if obj == 0.12 else [])
                m = Model(name=f"sweep {job.id} trial {i}", kind="surrogate", status=status, tags=tags,
                          job_id=job.id, params={"source": "sweep", "sweep_job": job.id, **cfg},
                          metrics={} if obj is None else {"objective": obj, "generation_ms": 2.5, "feasible": True},
                          origin="api", created_at=utcnow(), finished_at=utcnow())  # fmt: skip
                s.add(m)
                s.flush()
                ids.append(m.id)
            sweep_id = int(job.id)
            batch = Job(kind="experiment_batch", status="succeeded", params={"seeds": [0, 1], "plant": "rig"},
                        progress=1.0, created_at=utcnow(), finished_at=utcnow())  # fmt: skip
            s.add(batch)
            s.flush()
            batch_id = int(batch.id)
    finally:
        db.dispose()
    art = svc.data_dir / "artifacts" / "jobs"
    (art / str(sweep_id)).mkdir(parents=True, exist_ok=True)
    (art / str(sweep_id) / "sweep.json").write_text(json.dumps({
        "trials": 4, "finished": 3, "feasible": 3, "best_model_id": ids[1], "best_objective": 0.12,
        "best_generation_ms": 2.5, "best_params": TRIALS[1][0], "sweep_s": 21.0, "table": [],
    }))  # fmt: skip
    rows = [
        {"seed": sd, "instance_seed": inst, "label": "small", "controller": {"population": 32},
         "itae": 1.0 + sd + (inst or 0) / 10, "mean_error": 0.1 * (1 + sd), "median_error": 0.08 * (1 + sd)}
        for sd in (0, 1) for inst in (None, 5)
    ]  # fmt: skip
    result = {"rows": rows, "table": aggregate(rows, ["label", "instance_seed"], ["itae", "mean_error"])}
    (art / str(batch_id)).mkdir(parents=True, exist_ok=True)
    (art / str(batch_id) / "batch.json").write_text(json.dumps(json_safe(result)))
    return sweep_id, ids, batch_id, result


def test_sweep_and_batch_pages_show_trials_plots_and_the_aggregate(
    service: Service, page: Watched, shots: Path
) -> None:
    sweep_id, ids, batch_id, batch = _seed(service)
    pg = page.page

    pg.goto("/sweeps")
    assert pg.locator("nav[aria-label=Sections] a[href='/sweeps']").get_attribute("aria-current") == "page"
    assert pg.locator("nav[aria-label=Sections] a[href='/batches']").count() == 1
    row = pg.locator(f"#sweeps tr:has(a[href='/sweeps/{sweep_id}'])")
    assert "0.12" in row.inner_text() and f"model {ids[1]}" in row.inner_text()
    row.locator(f"a[href='/sweeps/{sweep_id}']").click()
    pg.wait_for_url(f"**/sweeps/{sweep_id}")

    # The trials table: sorted by objective, the best first and highlighted, the stopped trial last.
    order = [
        int(x) for x in pg.locator("#trials tbody tr").evaluate_all("rs => rs.map(r => r.dataset.model)")
    ]
    assert order == [ids[1], ids[2], ids[0], ids[3]]
    best_row = pg.locator("#trials tbody tr.best")
    assert best_row.count() == 1 and best_row.get_attribute("data-model") == str(ids[1])
    assert "best" in best_row.inner_text() and "ramp" in best_row.inner_text()
    # One scatter per hyper-parameter, each with its 3 scored trials, the best marked; parallel coordinates.
    figs = pg.locator("#scatters figure")
    assert figs.count() == 5
    for i in range(5):
        assert figs.nth(i).locator("circle").count() == 3
        assert figs.nth(i).locator("circle[data-best]").count() == 1
    assert (
        pg.locator("#parallel polyline").count() == 3
        and pg.locator("#parallel polyline[data-best]").count() == 1
    )
    pg.screenshot(path=str(shots / "sweep-detail.png"), full_page=True)

    pg.locator("#sort-objective").click()  # descending
    pg.wait_for_url("**sort=-objective")
    order = [
        int(x) for x in pg.locator("#trials tbody tr").evaluate_all("rs => rs.map(r => r.dataset.model)")
    ]
    assert order == [ids[0], ids[2], ids[1], ids[3]]

    pg.locator("#best-link").click()
    pg.wait_for_url(f"**/models/{ids[1]}")
    pg.locator("#rec-status[data-status='succeeded']").wait_for()

    # The batch: one aggregate row per (setting, instance, metric) with n, mean, std and the 95 % CI.
    pg.goto(f"/batches/{batch_id}")
    rows = pg.locator("#aggregate tbody tr")
    assert rows.count() == 4  # 2 instances × 2 metrics
    first = rows.nth(0).locator("td").all_inner_texts()
    g = batch["table"][0]
    assert first[:3] == ["small", "default robot", "itae"] and first[3] == "2"
    assert first[4] == f"{g['itae']['mean']:.4g}" and first[5] == f"{g['itae']['std']:.4g}"
    assert "n < 3" in g["itae"]["ci_note"] and first[6] == "—"  # n = 2: too few for an interval
    assert pg.locator("#rows tbody tr").count() == 4
    pg.screenshot(path=str(shots / "batch-detail.png"), full_page=True)
    pg.goto("/batches")
    assert pg.locator(f"#batches a[href='/batches/{batch_id}']").count() == 1
    assert page.problems() == []


def test_new_sweep_form_comes_from_the_schema_and_shows_the_servers_answer(
    service: Service, page: Watched, shots: Path
) -> None:
    pg = page.page
    pg.goto("/new/sweep")
    wait_ready(pg)
    assert pg.locator("#f-trials").input_value() == "8"
    assert pg.locator("#f-base").count() == 1 and pg.locator("#f-max_generation_ms").count() == 1
    pg.locator("#f-dataset_id").fill("987654")
    pg.locator("#submit").click()
    err = pg.locator("[data-error-for='dataset_id']")
    err.wait_for(state="visible")
    assert "does not exist" in err.inner_text()
    pg.screenshot(path=str(shots / "sweep-form.png"), full_page=True)
    assert page.problems(allow=frozenset({404})) == []
    pg.goto("/new/batch")
    assert pg.locator("#f-seeds").input_value() == "0"
    assert pg.locator("#f-reference").count() == 1 and pg.locator("#f-controllers").count() == 1
