"""Quality against compute per planner (issue 15 item 3): the points at equal rollout budgets, the figure and its
JSON, the command's bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from core.control.planners import rollout_budget
from core.experiments import planner_figures as pf
from core.experiments.presets import get_preset


def test_a_sweep_runs_every_planner_at_every_budget_on_the_same_reference(tmp_path: Path) -> None:
    """Real closed loops (a cheap one-step model driving the analytical plant, the smoke preset's references, one
    step target): every planner at two budgets, each sized to its budget, scored on the same seeded reference."""
    from .conftest import RelaxModel as AnalyticalStepModel  # a closed form: the loops take seconds

    p = get_preset("smoke").with_(hold_s=0.5)
    points = pf.sweep({"combined": AnalyticalStepModel()}, {"plant": "analytical"}, p, 0, "cpu", [16, 48],
                      n_steps=1, out=tmp_path)  # fmt: skip
    assert [(pt["budget"], pt["planner"]) for pt in points] == [
        (b, k) for b in (16, 48) for k in ("nempc", "mppi", "cem", "ps")
    ]
    for pt in points:
        cfg = pf.planner_budget(pt["planner"], p, 0, pt["budget"])
        assert pt["rollouts_per_step"] == rollout_budget(cfg)
        assert cfg.horizon == p.horizon and cfg.control_dt == p.control_dt and cfg.q == p.planner.q
        assert math.isfinite(pt["mean_error"]) and pt["mean_error"] >= 0
        assert pt["step_time_ms_median"] > 0 and pt["model"] == "combined"
        assert (tmp_path / "timeseries" / f"{pt['experiment']}.csv").is_file()
    # the sizes follow the budgets (CEM: the closest its inner iterations allow)
    for k in ("nempc", "mppi", "ps"):
        assert [pt["rollouts_per_step"] for pt in points if pt["planner"] == k] == [16, 48]
    # a seed fixes every draw: the same point again is the same number
    again = pf.sweep({"combined": AnalyticalStepModel()}, {"plant": "analytical"}, p, 0, "cpu", [16], ["mppi"],
                     n_steps=1)  # fmt: skip
    assert again[0]["mean_error"] == points[1]["mean_error"]
    with pytest.raises(ValueError, match="budgets"):
        pf.sweep({"combined": AnalyticalStepModel()}, {"plant": "analytical"}, p, 0, "cpu", [0])


def _pt(planner: str, budget: int, err: float, ms: float, model: str = "combined") -> dict[str, object]:
    return {"planner": planner, "model": model, "budget": budget, "rollouts_per_step": budget,
            "mean_error": err, "step_time_ms_median": ms, "experiment": f"x@{planner}_b{budget}"}  # fmt: skip


def test_the_figure_and_its_json_name_the_best_planner_per_model_and_budget(tmp_path: Path) -> None:
    points = [
        _pt("nempc", 100, 0.20, 3.0),
        _pt("mppi", 100, 0.10, 2.0),
        _pt("cem", 100, float("nan"), 4.0),  # a diverged run is kept in the JSON, never best, not drawn
        _pt("nempc", 400, 0.05, 9.0),
        _pt("mppi", 400, 0.07, 8.0),
        _pt("ps", 400, 0.02, 7.0, model="surrogate"),
    ]
    png, js = pf.write_planner_figure(
        points, tmp_path / "figures", json_dir=tmp_path, meta={"preset": "quick"}
    )
    assert png == tmp_path / "figures" / "planner_compute.png" and png.stat().st_size > 10_000
    data = json.loads(js.read_text())
    assert js == tmp_path / "planner_compute.json" and data["meta"] == {"preset": "quick"}
    assert len(data["points"]) == 6
    assert data["best"] == {
        "combined@100": {"planner": "mppi", "mean_error": 0.10},
        "combined@400": {"planner": "nempc", "mean_error": 0.05},
        "surrogate@400": {"planner": "ps", "mean_error": 0.02},
    }
    png2, _ = pf.write_planner_figure(points, tmp_path / "f2", png=False)
    assert png2 is None and not (tmp_path / "f2" / "planner_compute.png").exists()
    assert (tmp_path / "f2" / "planner_compute.json").is_file()


def test_reproduces_table2_per_planner_becomes_points_at_the_presets_budget() -> None:
    p = get_preset("quick")
    metrics = {"mean_error": 0.1, "median_error": 0.08, "std_error": 0.02, "itae": 1.0, "step_time_ms_median": 5.0,
               "wall_s": 30.0}  # fmt: skip
    ran = {"rig_surrogate": metrics, "rig_combined": metrics, "rig_combined@mppi": {**metrics, "mean_error": 0.2},
           "rig_combined@cem": metrics, "rig_combined_sine": metrics}  # fmt: skip
    points = pf.points_from_experiments(ran, p, 0)
    assert [(pt["model"], pt["planner"]) for pt in points] == [
        ("surrogate", "nempc"),
        ("combined", "nempc"),
        ("combined", "mppi"),
        ("combined", "cem"),
    ]
    assert all(pt["budget"] == p.population == 400 for pt in points)
    assert points[2]["mean_error"] == 0.2 and points[2]["rollouts_per_step"] == 400
    assert points[3]["rollouts_per_step"] == rollout_budget(pf.planner_budget("cem", p, 0))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--from", "nowhere"], "--from:"),
        (["--budgets", "100,x"], "--budgets:"),
        (["--budgets", "0"], "--budgets:"),
        (["--planners", "nempc,ilqg"], "--planners:"),
        (["--models", "hybrid"], "--models:"),
        (["--steps", "0"], "--steps:"),
    ],
)
def test_the_command_refuses_bad_input_with_one_line(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "results.json").write_text(json.dumps({"preset": "smoke", "seed": 0}))
    argv = ["--from", str(tmp_path), *args] if args[0] != "--from" else args
    assert pf.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(message) and "\n" not in err


def test_each_presets_default_planner_is_the_compared_planner_at_its_budget() -> None:
    """quick: MPPI (measured best with the combined model on the rig at 400 rollouts per step, docs/control.md);
    smoke and paper keep NEMPC. The default shares the preset's horizon, rates, cost and bounds and its budget."""
    from core.experiments.reproduce import comparable_planner

    quick = get_preset("quick")
    assert quick.default_planner == "mppi"
    cfg = quick.default_planner_for(3)
    assert cfg == comparable_planner("mppi", quick, 3) and cfg.seed == 3
    assert rollout_budget(cfg) == quick.population and cfg.q == quick.planner.q
    for name in ("smoke", "paper"):
        p = get_preset(name)
        assert p.default_planner == "nempc" and p.default_planner_for(1) == p.planner_for(1)
