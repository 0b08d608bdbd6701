"""MCAP of a ``reproduce --adapt`` folder: the swaps and gate decisions on /events, the model errors and the model
version on /metrics, a text column (the planner per row) ignored."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from core.data.mcap import load_experiments, write_mcap
from core.experiments.runner import ExperimentResult

N, T = 30, 4


def test_an_adapt_folder_exports_its_swaps_and_model_errors(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(-0.5, 0.5, (N, 8))
    res = ExperimentResult(
        t=np.arange(N) * 0.02, ref=np.zeros((N, 2)), x_meas=x, x_true=x, u=np.full((N, 4), 200.0),
        cost=np.zeros(N), plan=rng.uniform(-0.5, 0.5, (N, T + 1, 2)), step_time_s=np.full(N, 0.01),
        deadline_miss=np.zeros(N, bool), segments=np.zeros(1), settings_version=np.zeros(N, np.int64),
        model_version=(np.arange(N) >= 20).astype(np.int64), planner=np.array(["nempc"] * N),
    )  # fmt: skip
    ts = tmp_path / "timeseries"
    res.write_csv(ts / "adapt_adaptive.csv")
    events = [{"kind": "refit", "step": 17, "t": 0.34, "accepted": True, "candidate": 1},
              {"kind": "model", "step": 20, "t": 0.4, "candidate": 1, "model_version": 1}]  # fmt: skip
    (ts / "adapt_adaptive.events.json").write_text(json.dumps(events))
    (tmp_path / "adapt.json").write_text(json.dumps({"experiments": {"adaptive": {"mean_error": 0.1}}}))
    (exp,) = load_experiments(tmp_path)
    assert (
        exp.name == "adapt_adaptive" and exp.metrics == {"mean_error": 0.1} and "planner" not in exp.columns
    )
    buf = io.BytesIO()
    write_mcap([exp], buf)
    reader = make_reader(io.BytesIO(buf.getvalue()))
    by: dict[str, list] = {}
    for _s, ch, msg in reader.iter_messages(log_time_order=True):
        by.setdefault(ch.topic, []).append((msg.log_time, json.loads(msg.data)))
    assert [(ns, m["kind"]) for ns, m in by["/events"]] == [(340_000_000, "refit"), (400_000_000, "model")]
    metrics = [m for _ns, m in by["/metrics"]]
    assert [m["model_version"] for m in metrics] == [0.0] * 20 + [1.0] * 10
    assert metrics[0]["model_error_1"] is None and metrics[-1]["model_error_h"] is not None
    assert "/extra" not in by  # the model's columns and the settings version are on /metrics
    assert [m["settings_version"] for m in metrics] == [0.0] * 30
