"""The pipeline's stage board (app/jobs/kinds/stages.py): states and times as the stages happen, the
experiment's length beside its time, and no ETA before there is a rate to measure it by."""

from __future__ import annotations

import json
from pathlib import Path

from app.jobs.kinds.stages import STAGES_FILE, Stage, StageBoard, plan_stages
from core.progress import ProgressEvent


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _board(tmp_path: Path) -> tuple[StageBoard, list[ProgressEvent], Clock]:
    stages = [
        Stage("datasets: rig", "datasets on the rig", "data", 0.0, 0.2, 0.2),
        Stage("training N_sim", "training", "training", 0.2, 0.6, 0.4),
        Stage("experiment rig_combined", "experiment rig_combined", "experiment", 0.6, 1.0, 12.0, 12.0),
    ]
    seen: list[ProgressEvent] = []
    clock = Clock()
    ended: list[str] = []
    board = StageBoard(seen.append, tmp_path, stages, on_stage_end=lambda s: ended.append(s.key), clock=clock)
    board.ended = ended  # type: ignore[attr-defined]
    return board, seen, clock


def _file(tmp_path: Path) -> dict:
    return json.loads((tmp_path / STAGES_FILE).read_text())


def test_stages_move_from_queued_to_running_to_done_with_their_times(tmp_path: Path) -> None:
    board, seen, clock = _board(tmp_path)
    assert [s["state"] for s in _file(tmp_path)["stages"]] == ["queued"] * 3
    board(ProgressEvent(0.0, "datasets: rig"))
    clock.t = 4.0
    board(ProgressEvent(0.1, "simulating rig"))
    assert [s["state"] for s in _file(tmp_path)["stages"]] == ["running", "queued", "queued"]
    assert seen[-1].eta_s is None  # nothing has finished: no rate to extrapolate from
    board(ProgressEvent(0.2, "training N_sim"))
    got = _file(tmp_path)["stages"]
    assert [s["state"] for s in got] == ["done", "running", "queued"]
    assert got[0]["started_at"] and got[0]["finished_at"] and got[0]["wall_s"] == 4.0
    assert board.ended == ["datasets: rig"]  # type: ignore[attr-defined]
    assert seen[-1].metrics["pipeline_stage"] == 1 and seen[-1].metrics["pipeline_stages"] == 3


def test_an_experiment_says_its_length_and_the_eta_uses_each_groups_rate(tmp_path: Path) -> None:
    board, seen, clock = _board(tmp_path)
    board(ProgressEvent(0.0, "datasets: rig"))
    clock.t = 2.0
    board(ProgressEvent(0.2, "training N_sim"))
    clock.t = 3.0
    board(ProgressEvent(0.21, "stage 1/2 n=3 epoch 1"))
    assert seen[-1].eta_s is None  # the running stage has less than 5 % of its own progress
    clock.t = 12.0
    board(ProgressEvent(0.4, "stage 2/2 n=6 epoch 1"))  # half of training in 10 s
    eta = seen[-1].eta_s
    assert eta is not None
    # 10 s left of training; the experiment at the overall rate (12 s for 0.4 of the bar) → 12 s
    assert abs(eta - (10.0 + 0.4 * 12.0 / 0.4)) < 1e-9
    board(ProgressEvent(0.6, "experiment rig_combined"))
    board(ProgressEvent(0.7, "rig_combined: t = 1.5 s"))
    assert seen[-1].message == "rig_combined: t = 1.5 s of 12 s"


def test_an_unplanned_stage_is_listed_where_it_happens_and_a_failure_marks_the_running_one(
    tmp_path: Path,
) -> None:
    board, _seen, _clock = _board(tmp_path)
    board(ProgressEvent(0.0, "datasets: rig"))
    board(ProgressEvent(0.15, "training something new"))
    board.close("failed")
    got = _file(tmp_path)
    assert [(s["key"], s["state"]) for s in got["stages"]] == [
        ("datasets: rig", "done"),
        ("training something new", "failed"),
        ("training N_sim", "queued"),
        ("experiment rig_combined", "queued"),
    ]
    assert got["state"] == "failed"
    assert [r["message"] for r in got["recent"]] == ["datasets: rig", "training something new"]


def test_the_plan_of_the_smoke_preset_lists_every_stage_in_order() -> None:
    from core.experiments.presets import get_preset

    stages = plan_stages({"preset": "smoke", "seed": 0})
    keys = [s.key for s in stages]
    assert keys[:4] == [
        "datasets: analytical",
        "datasets: rig",
        "training N_sim",
        "training N_err (combined)",
    ]
    assert "experiment rig_combined" in keys and keys[-2] == "figures"
    exp = next(s for s in stages if s.key == "experiment rig_combined")
    steps = get_preset("smoke").references(0)["steps"]
    from core.experiments.references import make_reference

    assert exp.duration_s == make_reference(steps).duration
    spans = [(s.lo, s.hi) for s in stages]
    assert all(lo <= hi for lo, hi in spans) and spans == sorted(spans)
