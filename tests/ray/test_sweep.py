"""A small sweep (8 trials, smoke sizes) on Ray Tune finishes, records every trial and registers its best bundle."""

from __future__ import annotations

import json
from typing import Any

import pytest
import torch

from app.db.models import Dataset as DatasetRecord
from app.db.models import Job, MetricPoint, Model
from app.jobs import store
from core.data.format import save_dataset
from core.data.generate import generate_dataset
from core.experiments.sweep import CURRICULA, SEARCH_SPACE, trial_config
from core.learning.bundle import load_bundle
from tests.ray.conftest import request_cancel, wait_job


def test_trial_config_maps_every_hyper_parameter() -> None:
    cfg = trial_config({"hidden": 16, "depth": 2, "lr": 1e-3, "dropout": 0.2, "curriculum": "steep"})
    assert (cfg.net.x_hidden, cfg.net.u_hidden, cfg.net.out_hidden) == (16, 16, 32)
    assert (cfg.net.x_layers, cfg.net.u_layers, cfg.net.out_layers) == (2, 2, 2)
    assert cfg.lr == 1e-3 and cfg.net.dropout == 0.2
    assert [(s.horizon, s.epochs) for s in cfg.stages] == list(CURRICULA["steep"])
    assert set(SEARCH_SPACE) == {"hidden", "depth", "lr", "dropout", "curriculum"}


@pytest.mark.slow
def test_sweep_of_8_smoke_trials_registers_every_trial_and_the_best(supervisor: Any) -> None:
    data_dir = supervisor.data_dir
    ds = generate_dataset("analytical", 4, 3.0, 0)
    with supervisor.db.write() as s:
        rec = DatasetRecord(name="sweep data", plant="analytical", status="succeeded", origin="api", runs=4)
        s.add(rec)
        s.flush()
        out = data_dir / "artifacts" / "datasets" / str(rec.id)
        save_dataset(ds, out)
        rec.artifact_dir = str(out.relative_to(data_dir))
        params = {
            "dataset_id": rec.id,
            "trials": 8,
            "concurrency": 2,
            "population": 64,
            "max_generation_ms": 1e4,
        }
        job = store.enqueue(s, "sweep", params)
        job_id = int(job.id)
    supervisor.wake()
    status, error = wait_job(supervisor, job_id)
    assert status == "succeeded", error
    summary = json.loads((data_dir / "artifacts" / "jobs" / str(job_id) / "sweep.json").read_text())
    with supervisor.db.read() as s:
        trials = s.query(Model).filter(Model.job_id == job_id).all()
        job = s.get(Job, job_id)
        assert job is not None
        best = [m for m in trials if "best" in m.tags]
        assert len(trials) == 8 and len(best) == 1
        b = best[0]
        assert summary["best_model_id"] == b.id and summary["trials"] == 8
        assert b.status == "succeeded" and b.artifact_dir
        done = [m for m in trials if m.status == "succeeded"]
        assert all(m.status in {"succeeded", "cancelled"} for m in trials)
        assert b.metrics["objective"] == min(m.metrics["objective"] for m in done)
        assert {"hidden", "depth", "lr", "dropout", "curriculum"} <= set(b.params)
        assert b.metrics["feasible"] and b.metrics["generation_ms"] > 0
        for m in trials:  # every trial has its curve
            n = (
                s.query(MetricPoint)
                .filter(MetricPoint.record_type == "model", MetricPoint.record_id == m.id)
                .count()
            )
            assert n >= 2 * 2, f"trial {m.id} has {n} curve points"
        best_dir = data_dir / b.artifact_dir
    model = load_bundle(best_dir)
    x = torch.zeros(3, 8) + torch.tensor([100.0, 100, 100, 100, 0, 0, 0, 0])
    assert model.step(x, torch.full((3, 4), 150.0)).shape == (3, 8)


def test_cancelled_sweep_is_cancelled(supervisor: Any) -> None:
    data_dir = supervisor.data_dir
    with supervisor.db.write() as s:
        rec = DatasetRecord(name="sweep data", plant="analytical", status="succeeded", origin="api", runs=4)
        s.add(rec)
        s.flush()
        out = data_dir / "artifacts" / "datasets" / str(rec.id)
        save_dataset(generate_dataset("analytical", 4, 3.0, 1), out)
        rec.artifact_dir = str(out.relative_to(data_dir))
        job_id = int(store.enqueue(s, "sweep", {"dataset_id": rec.id, "trials": 8, "population": 64}).id)
    supervisor.wake()
    requested = False

    def cancel_when_trials_run(status: str) -> None:
        nonlocal requested
        tune_dir = data_dir / "artifacts" / "jobs" / str(job_id) / "tune"
        if not requested and status == "running" and (tune_dir / "sweep").is_dir():
            request_cancel(supervisor, job_id)
            requested = True

    status, error = wait_job(supervisor, job_id, on_poll=cancel_when_trials_run)
    assert requested and status == "cancelled", error
