"""Issue 18, items 3, 8, 10 and 11 and the artifact previews, each in a real browser against a real ``softmpc
serve`` (the session's service, two workers).

One smoke pipeline ("Reproduce the paper") runs for the whole module (started by the first test that needs it
and watched while it runs); its models, experiments and figures serve the later tests. Records that need no
computation are written with ``app.db.recording.record``, as the CLI writes them. Waits are bounded by work
(a job's state, an element's appearance) with margins for a loaded machine, never by a fixed time.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.browser.conftest import Service, Watched, new_context, wait_ready

pytestmark = pytest.mark.browser

TERMINAL = {"succeeded", "failed", "cancelled", "lost"}
#: A smoke pipeline takes about a minute on an idle 2-core machine; margins for twice the load and more.
PIPELINE_S = 900.0


def _job(svc: Service, job_id: int) -> dict[str, Any]:
    return dict(svc.api("GET", f"/api/v1/jobs/{job_id}").json())


def _wait(cond: Any, what: str, timeout_s: float = 120.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = cond()
        if got:
            return got
        time.sleep(0.3)
    raise AssertionError(f"timed out waiting for {what}")


def _record(
    svc: Service, record_type: str, params: dict[str, Any], metrics: dict[str, Any], **fields: Any
) -> int:
    from app.db.recording import record

    name = fields.pop("name", "")
    with record(record_type, params=params, seed=0, data_dir=svc.data_dir, name=name) as rec:
        if fields:
            rec.set(**fields)
        rec.set_metrics(metrics)
    return int(rec.id)


def _total(svc: Service, kind: str) -> int:
    return int(svc.api("GET", f"/api/v1/{kind}?limit=1").json()["total"])


@pytest.fixture(scope="module")
def pipeline(service: Service) -> Iterator[dict[str, Any]]:
    """A smoke pipeline, just submitted (the test that first asks for it watches it run)."""
    r = service.api("POST", "/api/v1/pipelines", json={"preset": "smoke", "seed": 0})
    assert r.status_code == 202, r.text
    body = dict(r.json())
    yield body
    if _job(service, body["job_id"])["status"] not in TERMINAL:
        service.api("POST", f"/api/v1/jobs/{body['job_id']}/cancel")


def _finished(svc: Service, pipeline: dict[str, Any]) -> dict[str, Any]:
    job = _wait(
        lambda: (j := _job(svc, pipeline["job_id"]))["status"] in TERMINAL and j,
        "the pipeline to finish",
        PIPELINE_S,
    )
    assert job["status"] == "succeeded", job
    return dict(svc.api("GET", f"/api/v1/pipelines/{pipeline['id']}").json())


# ------------------------------------------------------------------------- 11. queued, not found, forms


def test_a_queued_run_says_it_is_queued_and_shows_no_live_view(service: Service, page: Watched) -> None:
    """Item 11: a queued run's page promised a live view that was not there."""
    sleepers = [
        service.api("POST", "/api/v1/jobs", json={"kind": "sleep", "seconds": 600, "steps": 600}).json()["id"]
        for _ in range(2)
    ]
    try:
        _wait(lambda: all(_job(service, j)["status"] == "running" for j in sleepers), "both workers busy")
        body = {
            "plant": {"plant": "analytical"},
            "planner": {"planner": "nempc", "population": 16, "control_dt": 0.02},
            "reference": {"kind": "random_steps", "n": 2, "hold_s": 1.0},
            "name": "waits for a worker",
        }
        r = service.api("POST", "/api/v1/experiments", json=body)
        assert r.status_code == 202, r.text
        exp = r.json()
        assert _job(service, exp["job_id"])["status"] == "queued"
        pg = page.page
        pg.goto(f"/experiments/{exp['id']}")
        wait_ready(pg)
        pg.locator('#rec-status[data-status="queued"]').wait_for()
        pg.locator("#progress-msg", has_text="Queued").wait_for()
        plots = pg.locator('#plots[data-state="queued"]')
        plots.wait_for()
        assert "live 3D view and the plots appear once it runs" in plots.inner_text()
        assert pg.locator("#live").is_hidden()
        assert "the live view above shows it" not in pg.locator("main").inner_text()
        service.api("POST", f"/api/v1/jobs/{exp['job_id']}/cancel")
    finally:
        for j in sleepers:
            service.api("POST", f"/api/v1/jobs/{j}/cancel")
    _wait(lambda: all(_job(service, j)["status"] in TERMINAL for j in sleepers), "the sleepers to stop", 60)
    assert page.problems(allow=frozenset({404})) == []


@pytest.mark.parametrize(
    ("path", "title"),
    [
        ("/experiments/999", "Experiment 999 not found"),
        ("/models/999", "Model 999 not found"),
        ("/datasets/999", "Dataset 999 not found"),
        ("/pipelines/999", "Pipeline 999 not found"),
        ("/jobs/999", "Job 999 not found"),
        ("/sweeps/999", "Sweep 999 not found"),
        ("/batches/999", "Batch 999 not found"),
    ],
)
def test_every_kind_of_missing_record_says_not_found(
    service: Service, page: Watched, path: str, title: str
) -> None:
    """Item 11: a missing record's page said "Loading…" forever; sweeps and batches answered JSON."""
    pg = page.page
    resp = pg.goto(path)
    assert resp is not None and resp.status == 404
    wait_ready(pg)
    assert pg.locator("h1").inner_text().strip() == title
    assert "Loading" not in pg.locator("main").inner_text()
    assert "Batchs" not in pg.locator("main").inner_text()
    assert page.problems(allow=frozenset({404})) == []


def test_the_dataset_form_starts_on_the_rig(service: Service, page: Watched) -> None:
    """Item 11: the dataset form had no default plant."""
    pg = page.page
    pg.goto("/new/dataset")
    wait_ready(pg)
    assert pg.locator('[data-variant="plant"]').input_value() == "rig"
    assert pg.locator('[data-variant-of="plant"][data-variant-value="rig"]').is_visible()
    assert page.problems() == []


# --------------------------------------------------------------------------------------- 10. names


#: What an operator never reads: class and module names, the two spellings, "#16"-style names.
FORBIDDEN = (
    "RigConfig",
    "TrainConfig",
    "SamplingConfig",
    "NEMPCConfig",
    "ExperimentSpec",
    "JointParams",
    "core.",
    ":class:",
    "``",
    "Nsim",
    "Nerr",
    "kind = error",
    "E-stop (",
    "Cancel job",
    "latest batch",
    "OVERRIDE_BOUNDS",
)
HASH_NAMES = re.compile(r"#\s?\d+\s+#\d+|(^|[\s(])#\s\d+")


def _page_text(pg: Any) -> str:
    """Everything the page says, hidden variants and tooltips included."""
    return str(
        pg.evaluate(
            """() => document.body.textContent + ' ' + [...document.querySelectorAll('[title],[aria-label]')]
                 .map(e => (e.getAttribute('title') || '') + ' ' + (e.getAttribute('aria-label') || '')).join(' ')"""
        )
    )


def test_one_display_name_per_record_and_no_class_names_on_any_page(service: Service, page: Watched) -> None:
    """Item 10: the same run was "experiment 9", "experiment-9" and "# 16 #16"; forms showed class names."""
    mid = _record(service, "model", {"dt": 0.02}, {"val_loss": 0.1}, kind="combined")
    eid = _record(
        service,
        "experiment",
        {
            "plant": {"plant": "rig"},
            "model": {"kind": "record", "id": mid},
            "planner": {"planner": "nempc", "population": 16, "control_dt": 0.02},
        },
        {"mean_error": 0.2},
        model_id=mid,
        plant="rig",
    )
    named = _record(service, "experiment", {"plant": {"plant": "rig"}}, {"mean_error": 0.3}, name="ux run 1")
    want = {
        f"/experiments/{eid}": f"experiment {eid} · NEMPC + model {mid} on rig",
        f"/models/{mid}": f"model {mid} · combined model",
        f"/experiments/{named}": "ux run 1",
    }
    pg = page.page
    for path, name in want.items():
        pg.goto(path)
        wait_ready(pg)
        pg.locator("#rec-title", has_text=name).wait_for()
        assert pg.locator("#rec-title").inner_text() == name
        assert pg.locator("#rec-name").inner_text() == name
        assert pg.title() == f"{name} · softmpc"
    pg.goto(f"/experiments/{eid}")
    wait_ready(pg)
    pg.locator("#meta a", has_text=f"model {mid}").wait_for()
    pages = [
        "/",
        "/new/dataset",
        "/new/model",
        "/new/experiment",
        "/new/reproduce",
        "/new/batch",
        "/jobs/999",
    ]
    pages += [f"/experiments/{eid}", f"/models/{mid}", f"/experiments/{named}"]
    for path in pages:
        pg.goto(path)
        wait_ready(pg)
        pg.wait_for_function("() => !document.querySelector('main').innerText.includes('Loading…')")
        text = _page_text(pg)
        for bad in FORBIDDEN:
            assert bad not in text, f"{path} says {bad!r}"
        assert not HASH_NAMES.search(text), f"{path}: {HASH_NAMES.search(text)}"
    assert page.problems(allow=frozenset({404})) == []


# ------------------------------------------------------------------------ 8. pipeline progress, live


def test_the_pipeline_lists_its_stages_with_states_and_times_as_they_happen(
    service: Service, browser: Any, pipeline: dict[str, Any], shots: Path
) -> None:
    """Item 8: no list of stages while it ran, "t = 1.5 s" with no total, every stage stamped at the end,
    overview counts stuck at 0, a two-line log, a first ETA twice the real time."""
    ctx = new_context(browser, service)
    pg = ctx.new_page()
    pg.set_default_timeout(60_000)
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    overview = ctx.new_page()
    try:
        pg.goto(f"/pipelines/{pipeline['id']}")
        wait_ready(pg)
        table = pg.locator("#stages-table")
        table.wait_for(timeout=120_000)
        # While it runs: one stage running (with its start time), later ones queued.
        first = pg.locator('#stages-table tr[data-state="running"]')
        first.wait_for()
        assert pg.locator('#stages-table tr[data-state="queued"]').count() > 5
        assert re.search(r"\d\d:\d\d:\d\d", first.locator("td").nth(2).inner_text())
        keys = pg.locator("#stages-table tr[data-stage]").evaluate_all("rs => rs.map(r => r.dataset.stage)")
        assert "training N_sim" in keys and "experiment rig_combined" in keys and "figures" in keys
        if pg.locator('#stages-table tr[data-state="done"]').count() == 0:
            msg = pg.locator("#progress-msg").inner_text()  # no ETA before a stage finished
            assert "left" not in msg.replace("time left: estimated once a stage has finished", ""), msg

        # Records appear while it runs, and the overview counts them.
        def kids() -> int:
            return len(service.api("GET", f"/api/v1/pipelines/{pipeline['id']}").json()["children"]["models"])

        others = _total(service, "models") - kids()
        _wait(
            lambda: kids() > 0 or _job(service, pipeline["job_id"])["status"] in TERMINAL,
            "a model",
            PIPELINE_S,
        )
        running = _job(service, pipeline["job_id"])["status"] == "running"
        if running:
            overview.goto("/")
            wait_ready(overview)
            overview.wait_for_function(
                "n => Number(document.querySelector('[data-count=\"models\"]').textContent) > n",
                arg=others,
                timeout=60_000,
            )
            pg.locator("#children tr[data-record^='models:']").first.wait_for(timeout=60_000)
        # An experiment's time says its length.
        pg.locator("#recent-log li", has_text=re.compile(r"t = [0-9.]+ s of [0-9.]+ s")).first.wait_for(
            timeout=PIPELINE_S * 1000
        )
        pg.screenshot(path=str(shots / "pipeline-stages-running.png"), full_page=True)
        pg.locator('#rec-status[data-status="succeeded"]').wait_for(timeout=PIPELINE_S * 1000)
        assert running, "the pipeline finished before its records could be seen while it ran"
        pg.locator("#stages-summary", has_text="pipeline done").wait_for()
        states = pg.locator("#stages-table tr[data-stage]").evaluate_all("rs => rs.map(r => r.dataset.state)")
        assert set(states) <= {"done", "skipped"} and states.count("done") >= 10, states
        starts = pg.locator('#stages-table tr[data-state="done"] td:nth-child(3) time').evaluate_all(
            "ts => ts.map(t => t.getAttribute('datetime'))"
        )
        assert len(starts) == states.count("done") and len(set(starts)) > 3, starts  # not one stamp for all
        assert pg.locator("#recent-log li").count() >= 8
        assert errors == []
    finally:
        ctx.close()


# -------------------------------------------------------------------- 3. the pipeline's models' records


def test_pipeline_models_have_curves_metrics_dataset_and_training_time(
    service: Service, page: Watched, pipeline: dict[str, Any], shots: Path
) -> None:
    """Item 3: a model made by "Reproduce the paper" had no training curves, metrics or parameters; the loss
    curve marks the curriculum's stages."""
    rec = _finished(service, pipeline)
    models = [service.api("GET", f"/api/v1/models/{m}").json() for m in rec["children"]["models"]]
    by_name = {m["name"]: m for m in models}
    comb, sur = by_name["combined"], by_name["surrogate"]
    for m in (comb, sur):
        for key in ("val_angle_mae_2s", "n_params", "train_seconds"):
            assert isinstance(m["metrics"].get(key), int | float), (m["name"], key)
        assert m["dataset_id"] is not None and m["started_at"] and m["finished_at"]
        # The stage clock has one-second resolution: a quick training can start and end within the same second.
        assert m["started_at"] <= m["finished_at"] and m["metrics"]["train_seconds"] > 0
    assert comb["base_model_id"] == sur["id"] and comb["kind"] == "combined"
    resp = service.api("GET", f"/api/v1/models/{comb['id']}/metrics").json()
    series = {s["name"]: s for s in resp["series"]}
    assert {"loss", "val_loss", "stage", "horizon"} <= set(series)
    pg = page.page
    pg.goto(f"/models/{comb['id']}")
    wait_ready(pg)
    curves = pg.locator('#curves[data-state="finished"]')
    curves.wait_for()
    assert curves.locator("canvas").count() >= 1
    marks = curves.locator(".plot-markers li").all_inner_texts()
    assert marks == ["stage 2 · rollout 6 steps (from epoch 3)"], marks
    labels = curves.locator(".u-legend .u-series .u-label").all_inner_texts()
    assert labels[1:] == ["training loss", "validation loss"], labels
    assert "val_angle_mae_2s" in pg.locator("#metrics").inner_text()
    meta = pg.locator("#meta")
    meta.locator("a", has_text=f"dataset {comb['dataset_id']}").wait_for()
    assert "combined" in meta.inner_text()
    assert f"model {sur['id']}" in meta.inner_text()
    pg.screenshot(path=str(shots / "pipeline-model.png"), full_page=True)
    assert page.problems(allow=frozenset({404})) == []


def test_live_loss_curves_mark_the_stages_with_the_finished_labels(
    service: Service, page: Watched, pipeline: dict[str, Any]
) -> None:
    """Item 3: the live curve marks each new curriculum stage, with the labels of the finished curve; a
    cancelled training neither shows a full bar nor "Metrics: None."."""
    rec = _finished(service, pipeline)
    datasets = [service.api("GET", f"/api/v1/datasets/{d}").json() for d in rec["children"]["datasets"]]
    analytical = next(d for d in datasets if d["name"] == "analytical")
    overrides = {"stages": [{"horizon": 3, "epochs": 2}, {"horizon": 6, "epochs": 1000}], "patience": 1000,
                 "batch_size": 4}  # fmt: skip
    r = service.api(
        "POST",
        "/api/v1/models",
        json={"kind": "surrogate", "dataset_id": analytical["id"], "preset": "smoke", "overrides": overrides},
    )
    assert r.status_code == 202, r.text
    model = r.json()
    try:
        pg = page.page
        pg.goto(f"/models/{model['id']}")
        wait_ready(pg)
        live = pg.locator('#curves[data-state="live"]')
        live.wait_for(timeout=300_000)
        live.locator(".plot-markers li").first.wait_for(timeout=300_000)
        assert live.locator(".plot-markers li").all_inner_texts() == [
            "stage 2 · rollout 6 steps (from epoch 3)"
        ]
        labels = live.locator(".u-legend .u-series .u-label").all_inner_texts()
        assert labels[1:] == ["training loss", "validation loss"], labels
        assert pg.locator("#curves").inner_text().startswith("Loss per epoch")
    finally:
        service.api("POST", f"/api/v1/jobs/{model['job_id']}/cancel")
    _wait(lambda: _job(service, model["job_id"])["status"] == "cancelled", "the training to be cancelled", 60)
    pg.reload()
    wait_ready(pg)
    pg.locator('#rec-status[data-status="cancelled"]').wait_for()
    text = pg.locator("#progress-text")
    text.wait_for()
    assert text.inner_text().startswith("Cancelled") and text.inner_text() != "Cancelled at 100 %"
    assert int(pg.locator("#progress").get_attribute("aria-valuenow") or "100") < 100
    metrics = pg.locator("#metrics").inner_text()
    assert metrics.startswith("No metrics: cancelled before training finished"), metrics
    assert page.problems(allow=frozenset({404})) == []


# ------------------------------------------------------------- 11. figures; artifacts: full-size previews


def test_pipeline_figures_are_full_width_in_natural_order_and_enlarge(
    service: Service, page: Watched, pipeline: dict[str, Any], shots: Path
) -> None:
    """Item 11: figures at half size with no enlarge, Figure 8 sorted after 13."""
    _finished(service, pipeline)
    pg = page.page
    pg.goto(f"/pipelines/{pipeline['id']}")
    wait_ready(pg)
    figs = pg.locator("#figures figure")
    figs.first.wait_for(timeout=60_000)
    names = figs.evaluate_all("fs => fs.map(f => f.dataset.name.replace(/^.*\\//, ''))")
    assert names[0].startswith("figure8") and names.index("figure13_sine.png") > names.index(
        "figure12_error_hist.png"
    )
    img = figs.first.locator("img")
    pg.wait_for_function("i => i.complete && i.naturalWidth > 0", arg=img.element_handle())
    card = pg.locator("#figures").bounding_box()
    box = img.bounding_box()
    assert card is not None and box is not None and box["width"] > 0.95 * card["width"]
    figs.first.locator("button.figure-open").click()
    viewer = pg.locator("dialog#viewer[open]")
    viewer.wait_for()
    big = viewer.locator("img.viewer-img")
    pg.wait_for_function("i => i.complete && i.naturalWidth > 0", arg=big.element_handle())
    shown = big.bounding_box()
    natural = big.evaluate("i => i.naturalWidth")
    assert shown is not None and shown["width"] >= min(natural, 0.9 * 1366) - 2
    pg.screenshot(path=str(shots / "figure-viewer.png"))
    pg.keyboard.press("Escape")
    viewer.wait_for(state="detached")
    assert page.problems() == []


def test_a_time_series_artifact_opens_in_a_plot_view(
    service: Service, page: Watched, pipeline: dict[str, Any], shots: Path
) -> None:
    """Artifacts: a time series (CSV or Parquet) opens at full size in a plot view with its columns."""
    rec = _finished(service, pipeline)
    exps = [service.api("GET", f"/api/v1/experiments/{e}").json() for e in rec["children"]["experiments"]]
    rig = next(e for e in exps if e["name"] == "rig_combined")
    pg = page.page
    pg.goto(f"/experiments/{rig['id']}")
    wait_ready(pg)
    for label in ("Preview time series (csv)", "Preview time series (parquet)"):
        pg.get_by_role("button", name=label).click()
        viewer = pg.locator("dialog#viewer[open]")
        viewer.locator("#viewer-plot canvas").first.wait_for(timeout=60_000)
        picks = viewer.locator(".column-pick input")
        assert picks.count() > 5
        assert viewer.locator(".column-pick input:checked").count() == 4
        legend = viewer.locator(".u-legend .u-series .u-label").all_inner_texts()
        assert len(legend) == 5  # t and the four chosen columns
        unchecked = viewer.locator(".column-pick input:not(:checked)").first
        name = unchecked.get_attribute("value")
        unchecked.check()
        viewer.locator(".u-legend .u-series .u-label", has_text=name).first.wait_for()
        pg.screenshot(path=str(shots / f"series-viewer-{label.rsplit('(', 1)[1][:-1]}.png"))
        viewer.locator("#viewer-close").click()
        pg.locator("dialog#viewer[open]").wait_for(state="detached")
    assert page.problems() == []
