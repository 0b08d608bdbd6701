"""`reproduce --preset smoke` end to end: every artefact and the rig overrides carried to every use of the rig."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from core.experiments.reproduce import PAPER_TABLE2, reproduce

pytest.importorskip("core.data.generate")
pytest.importorskip("core.learning.train")

EXPERIMENTS = (
    "sim_surrogate",
    "rig_surrogate",
    "rig_combined",
    "rig_combined_sine",
    "rig_combined_ramp",
    "rig_combined_sine_preview",
    "rig_combined_ramp_preview",
    "rig_hybrid",
    "rig_history",
)


@pytest.fixture(scope="module")
def smoke(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("reproduce")
    return out, reproduce("smoke", out, seed=3, rig={"instance_seed": 5}, figures=True, hybrid=True)


def test_results_json_has_the_contracted_content(smoke: tuple[Path, dict]) -> None:
    out, result = smoke
    saved = json.loads((out / "results.json").read_text())
    assert saved["improvement"] == result["improvement"]  # the returned dict is what was written
    assert saved["preset"] == "smoke" and saved["seed"] == 3 and saved["meaningless"] is True
    assert saved["rig"]["plant"] == "rig" and saved["rig"]["instance_seed"] == 5  # the typed spec, in full
    assert set(EXPERIMENTS) <= set(saved["experiments"])
    for name in EXPERIMENTS:
        m = saved["experiments"][name]
        for key in (
            "mean_error",
            "median_error",
            "std_error",
            "itae",
            "step_time_ms_median",
            "step_time_ms_p99",
        ):
            assert m[key] >= 0, (name, key)
    imp, ex = saved["improvement"], saved["experiments"]
    assert imp["itae"] == pytest.approx(1 - ex["rig_combined"]["itae"] / ex["rig_surrogate"]["itae"])
    assert imp["mean_error"] == pytest.approx(
        1 - ex["rig_combined"]["mean_error"] / ex["rig_surrogate"]["mean_error"]
    )
    for key in (
        "surrogate_vs_analytical_angle_mae_2s",
        "surrogate_vs_rig_angle_mae_2s",
        "combined_vs_rig_angle_mae_2s",
    ):
        assert saved["models"][key] > 0
    assert saved["timing"]["total_s"] > 0 and saved["code_revision"]
    # beyond the paper: each variant against the paper's combined model, open loop and closed loop
    k = saved["experiment_preset"]["error_history"]
    assert k > 1 and {"paper", "no_guards", "hybrid", f"history_{k}"} <= set(saved["variants"])
    for name in ("hybrid", "history"):
        got = saved["improvement_variants"][name]["itae"]
        assert got == pytest.approx(1 - ex[f"rig_{name}"]["itae"] / ex["rig_combined"]["itae"])
    assert (out / "models" / "combined_history").is_dir()


def test_rig_overrides_reach_the_data_and_every_rig_experiment(smoke: tuple[Path, dict]) -> None:
    out, result = smoke
    meta = json.loads((out / "datasets" / "rig" / "metadata.json").read_text())
    assert '"instance_seed": 5' in json.dumps(meta["plant"])
    for name in EXPERIMENTS:
        with (out / "timeseries" / f"{name}.csv").open() as f:
            header = next(csv.reader(f))
            rows = sum(1 for _ in f)
        for col in (
            "t",
            "ref_u",
            "ref_v",
            "u",
            "v",
            "u_meas",
            "v_meas",
            "p_ref1",
            "p_ref2",
            "p_ref3",
            "p_ref4",
        ):
            assert col in header
        assert rows == result["experiments"][name]["n_steps"]


def test_table2_and_figures(smoke: tuple[Path, dict]) -> None:
    out, _ = smoke
    table = (out / "table2.md").read_text()
    assert "meaningless" in table.lower() or "mean nothing" in table
    assert f"{PAPER_TABLE2['rig_surrogate']['itae']:.4f}" in table
    assert f"{PAPER_TABLE2['rig_combined']['median_error']:.4f}" in table
    figs = {p.name for p in (out / "figures").glob("*.png")}
    assert {
        "figure8_sim.png",
        "figure11_rig_steps.png",
        "figure12_error_hist.png",
        "figure13_sine.png",
    } <= figs


def test_reusing_both_models_reruns_the_same_experiment_without_training(
    smoke: tuple[Path, dict], tmp_path: Path
) -> None:
    """``surrogate_bundle`` + ``combined_bundle``: no N_sim / N_err training, and the same seeded closed loop
    (simulated time) gives the same numbers as the run that trained the models."""
    out, result = smoke
    models = out / "models"
    again = reproduce(
        "smoke",
        tmp_path / "again",
        seed=3,
        rig={"instance_seed": 5},
        figures=False,
        hybrid=False,
        error_history=1,
        surrogate_bundle=models / "surrogate",
        combined_bundle=models / "combined",
        experiments=("rig_surrogate", "rig_combined"),
    )
    assert "train_error_s" not in again["timing"]
    assert again["models"]["error_train"]["reused_bundle"] == str(models / "combined")
    for name in ("rig_surrogate", "rig_combined"):
        for key in ("mean_error", "itae", "n_steps"):
            assert again["experiments"][name][key] == pytest.approx(
                result["experiments"][name][key], rel=1e-9
            )
    with pytest.raises(ValueError, match="combined_bundle"):
        reproduce("smoke", tmp_path / "bad", combined_bundle=models / "combined")
    assert again["experiments"]["rig_combined"]["precision"] == "float32"


def test_the_planner_s_precision_is_the_one_asked_for_and_recorded(
    smoke: tuple[Path, dict], tmp_path: Path
) -> None:
    """``precision``: every experiment's planner runs its model in that precision (bfloat16 here, forced even where
    the CPU emulates it), recorded per experiment and in the controller; a bad value names the field."""
    out, result = smoke
    bf16 = reproduce("smoke", tmp_path / "bf16", seed=3, figures=False, hybrid=False, error_history=1,
                     surrogate_bundle=out / "models" / "surrogate", combined_bundle=out / "models" / "combined",
                     experiments=("rig_combined",), precision="bfloat16")  # fmt: skip
    assert bf16["experiments"]["rig_combined"]["precision"] == "bfloat16"
    assert bf16["controller"]["precision"] == "bfloat16"
    assert bf16["experiments"]["rig_combined"]["n_steps"] == result["experiments"]["rig_combined"]["n_steps"]
    with pytest.raises(ValueError, match="precision"):
        reproduce("smoke", tmp_path / "bad", precision="float16")


def test_table2_in_real_time_reports_the_timing_and_how_much_of_each_run_ran(
    smoke: tuple[Path, dict], tmp_path: Path
) -> None:
    """``mode="realtime"``: the rig on the wall clock, the asynchronous planner; each experiment records the share
    of its reference that ran, its safety stop (if any), its deadline misses and plan age; table2.md has them."""
    out, _ = smoke
    rt = reproduce(
        "smoke",
        tmp_path / "rt",
        seed=3,
        rig={"instance_seed": 5},
        figures=False,
        hybrid=False,
        error_history=1,
        surrogate_bundle=out / "models" / "surrogate",
        combined_bundle=out / "models" / "combined",
        experiments=("rig_surrogate", "rig_combined"),
        mode="realtime",
        planning="async",
    )
    for name in ("rig_surrogate", "rig_combined"):
        m = rt["experiments"][name]
        assert 0 < m["completed_fraction"] <= 1
        if m["safety_stop"] is None:  # a loaded machine may stop a run (plan_stale): then it covers less
            assert m["completed_fraction"] == pytest.approx(1.0, abs=0.02)
        else:
            assert m["completed_fraction"] < 1 and m["safety_stop"]["kind"]
        assert m["deadline_misses"] >= 0 and m["plan_age_p99_ms"] > 0 and m["plant_clock"]["slip_s"] >= 0
    text = (tmp_path / "rt" / "table2.md").read_text()
    assert "Real time (wall clock" in text and "| rig_combined |" in text
