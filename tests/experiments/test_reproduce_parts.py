"""Pieces of the reproduce pipeline: the rig's spec, data from a learned plant, Table 2's layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.experiments.reproduce import (
    EXPERIMENT_PRESETS,
    PAPER_TABLE2,
    make_dataset,
    rig_spec,
    table2_markdown,
)


def test_rig_overrides_make_the_rig_spec_and_a_plant_replaces_it() -> None:
    assert rig_spec(None)["plant"] == "rig" and rig_spec(None)["instance_seed"] is None
    assert rig_spec({"instance_seed": 7})["instance_seed"] == 7
    learned = {"plant": "learned", "model": {"kind": "bundle", "path": "/x"}}
    assert rig_spec(learned) == {**learned, "sensing": False}
    with pytest.raises(
        ValueError, match="stiffness_scale"
    ):  # validated as a plant spec, before anything runs
        rig_spec({"stiffness_scale": -5})


def test_a_learned_plant_gives_runs_on_its_own_grid(dlmpc_dir: Path) -> None:
    spec = {"plant": "learned", "model": {"kind": "bundle", "path": str(dlmpc_dir)}}
    ds = make_dataset(spec, 2, 1.0, seed=4)
    again = make_dataset(spec, 2, 1.0, seed=4)
    assert len(ds.runs) == 2 and ds.dt == pytest.approx(0.02)
    for r, r2 in zip(ds.runs, again.runs, strict=True):
        assert r.t.shape == (51,) and r.x_true is not None
        assert np.all((r.u >= 8) & (r.u <= 400))
        assert np.array_equal(r.u, r2.u) and np.allclose(r.x, r2.x)
    assert not np.array_equal(ds.runs[0].u, ds.runs[1].u)
    assert ds.metadata["plant"]["kind"] == "learned"


def test_table2_puts_the_paper_beside_ours() -> None:
    m = {"itae": 2.5, "mean_error": 0.2, "median_error": 0.1, "std_error": 0.15, "step_time_ms_median": 12.0}
    result = {
        "preset": "quick",
        "seed": 0,
        "rig": {"plant": "rig"},
        "meaningless": False,
        "timing": {"threads": 1},
        "controller": {"population": 400},
        "experiments": {"rig_surrogate": m, "rig_combined": {**m, "itae": 0.5}, "sim_surrogate": m},
        "improvement": {"itae": 0.8, "mean_error": 0.5, "median_error": 0.6},
    }
    table = table2_markdown(result)
    assert "| N_sim | 2.5000 | 128.3496 | 0.2000 | 0.3782 |" in table
    assert f"| N_sim + N_err | 0.5000 | {PAPER_TABLE2['rig_combined']['itae']:.4f} |" in table
    assert "ITAE -80 %, mean -50 %, median -60 %" in table
    assert "| sim_surrogate |" in table and "mean nothing" not in table


def test_presets_share_one_controller_shape() -> None:
    assert EXPERIMENT_PRESETS["paper"].population == 1500 and EXPERIMENT_PRESETS["paper"].control_dt == 0.01
    assert EXPERIMENT_PRESETS["smoke"].meaningless and not EXPERIMENT_PRESETS["quick"].meaningless


def test_compared_planners_share_the_presets_horizon_rates_and_rollout_budget() -> None:
    from core.control.planners import rollout_budget
    from core.experiments.presets import PRESETS
    from core.experiments.reproduce import comparable_planner

    p = PRESETS["quick"]
    for kind in ("mppi", "cem", "ps"):
        cfg = comparable_planner(kind, p, seed=4)
        assert cfg.planner == kind and cfg.seed == 4
        assert (cfg.horizon, cfg.knots, cfg.control_dt, cfg.dt) == (p.horizon, p.knots, p.control_dt, 0.02)
        assert tuple(cfg.q) == tuple(p.planner.q) and tuple(cfg.r) == tuple(p.planner.r)
        assert abs(rollout_budget(cfg) - p.population) <= 0.1 * p.population
    with pytest.raises(ValueError, match="planners"):
        comparable_planner("teapot", p, seed=0)


def test_table2_lists_every_planner_beside_nempc() -> None:
    m = {"itae": 2.5, "mean_error": 0.2, "median_error": 0.1, "std_error": 0.15, "step_time_ms_median": 12.0}
    result = {
        "preset": "quick", "seed": 0, "rig": {"plant": "rig"}, "meaningless": False, "timing": {"threads": 1},
        "controller": {"population": 400}, "improvement": {},
        "experiments": {"rig_surrogate": m, "rig_combined": m, "rig_surrogate@mppi": {**m, "itae": 3.0},
                        "rig_combined@mppi": {**m, "itae": 1.0}},
    }  # fmt: skip
    table = table2_markdown(result)
    assert "| mppi | N_sim + N_err | 1.0000 |" in table and "| nempc | N_sim | 2.5000 |" in table
    assert "| rig_combined@mppi |" not in table  # not listed again among the other experiments
