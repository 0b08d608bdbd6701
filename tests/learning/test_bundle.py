"""Bundles: reload to identical outputs, self-describing metadata, the combined bundle's base reference."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from core.data.format import Run
from core.learning.bundle import load_bundle, read_metadata, save_bundle
from core.learning.config import PaperNetConfig, Stage, TrainConfig
from core.learning.dlmpc import DlmpcModel
from core.learning.networks import StepModel
from core.learning.train import train_error, train_surrogate
from core.state import INPUT_NAMES, STATE_NAMES

CFG = TrainConfig(
    net=PaperNetConfig(x_hidden=16, u_hidden=16, out_hidden=32, x_layers=1, out_layers=3),
    stages=(Stage(horizon=4, epochs=2),),
    batch_size=32,
    windows_per_epoch=64,
    val_windows=32,
)


def _xu(run: Run, b: int = 16) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.as_tensor(run.x[:b], dtype=torch.float32), torch.as_tensor(run.u[:b], dtype=torch.float32)


@pytest.mark.parametrize("net", [None, {"arch": "public", "hidden": 24, "dropout": 0.3}])
def test_saved_surrogate_reloads_to_identical_outputs(
    tmp_path: Path, sim_runs: list[Run], net: dict | None
) -> None:
    res = train_surrogate(sim_runs, preset=CFG, seed=1, overrides={"net": net} if net else None)
    save_bundle(res.model, tmp_path / "b", {**res.metadata, "metrics": res.metrics, "history": res.history})
    loaded = load_bundle(tmp_path / "b")
    assert isinstance(loaded, StepModel) and loaded.kind == "surrogate"
    x, u = _xu(sim_runs[1])
    assert torch.equal(loaded.step(x, u), res.model.step(x, u))
    assert torch.equal(loaded(x, u), res.model(x, u))
    meta = read_metadata(tmp_path / "b")
    assert meta["dt"] == 0.02
    assert meta["state_names"] == list(STATE_NAMES) and meta["input_names"] == list(INPUT_NAMES)
    assert meta["architecture"]["sim"] == res.config.net.model_dump(mode="json")
    assert meta["train_config"]["stages"] == [{"horizon": 4, "epochs": 2}]
    assert meta["seed"] == 1
    assert meta["versions"]["torch"] == torch.__version__
    assert len(meta["normalisation"]["sim"]["state_std"]) == 8
    assert meta["metrics"]["val_angle_mae_2s"] == pytest.approx(res.metrics["val_angle_mae_2s"])
    assert len(meta["history"]) == len(res.history)


def test_bundle_loads_in_float64_and_has_no_trainable_weights(tmp_path: Path, sim_runs: list[Run]) -> None:
    res = train_surrogate(sim_runs, preset=CFG, seed=0)
    save_bundle(res.model, tmp_path / "b", res.metadata)
    m64 = load_bundle(tmp_path / "b", dtype=torch.float64)
    x, u = _xu(sim_runs[0])
    y64 = m64.step(x.double(), u.double())
    assert y64.dtype == torch.float64
    torch.testing.assert_close(y64.float(), res.model.step(x, u), rtol=1e-4, atol=1e-3)
    assert not any(p.requires_grad for p in m64.parameters())
    # forward stays differentiable with respect to its inputs (for gradient-based users)
    xg = x.clone().requires_grad_(True)
    load_bundle(tmp_path / "b")(xg, u).sum().backward()
    assert xg.grad is not None and torch.isfinite(xg.grad).all()


def test_combined_bundle_holds_both_nets_and_references_its_base(
    tmp_path: Path, sim_runs: list[Run], rig_runs: list[Run]
) -> None:
    base_res = train_surrogate(sim_runs, preset=CFG, seed=0)
    save_bundle(base_res.model, tmp_path / "sim", base_res.metadata)
    base = load_bundle(tmp_path / "sim")
    assert isinstance(base, StepModel)
    res = train_error(rig_runs, base, preset=CFG, seed=0)
    save_bundle(res.model, tmp_path / "comb", res.metadata)
    comb = load_bundle(tmp_path / "comb")
    assert isinstance(comb, StepModel) and comb.kind == "combined"
    x, u = _xu(rig_runs[0])
    assert torch.equal(comb.step(x, u), res.model.step(x, u))
    meta = json.loads((tmp_path / "comb" / "metadata.json").read_text())
    assert meta["base"]["id"] == read_metadata(tmp_path / "sim")["id"]
    assert meta["base"]["path"] == str((tmp_path / "sim").resolve())
    assert set(meta["architecture"]) == {"sim", "err"}
    # the error net's statistics are the rig data's, the surrogate's its own
    assert meta["normalisation"]["sim"] == read_metadata(tmp_path / "sim")["normalisation"]["sim"]
    assert meta["normalisation"]["err"] != meta["normalisation"]["sim"]


def test_load_bundle_reads_the_papers_published_networks(dlmpc_dir: Path, paper_rig: DlmpcModel) -> None:
    m = load_bundle(dlmpc_dir)
    assert isinstance(m, DlmpcModel) and m.err is not None
    x = torch.tensor([[200.0, 200.0, 200.0, 200.0, 0.0, 0.0, 0.0, 0.0]])
    u = torch.tensor([[300.0, 100.0, 250.0, 150.0]])
    assert torch.equal(m.step(x, u), paper_rig.step(x, u))


def test_load_bundle_rejects_what_is_not_a_bundle(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="not a model bundle"):
        load_bundle(tmp_path)
    (tmp_path / "metadata.json").write_text(json.dumps({"schema_version": 99}))
    with pytest.raises(ValueError, match="schema_version"):
        load_bundle(tmp_path)
