"""The whole hardware path over loopback against the emulator: data collection (→ N_err training) and a
closed-loop NEMPC experiment in real time, over UDP and over ROS 2 (smoke sizes)."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from core.control.config import NEMPCConfig
from core.control.nempc import NEMPC
from core.data.format import load_dataset, save_dataset
from core.experiments.references import StepReference
from core.experiments.runner import run_closed_loop
from core.hardware.collect import collect_dataset
from core.learning.dlmpc import load_dlmpc
from core.plants.analytical import AnalyticalPlant
from tests.hardware.conftest import hardware


@pytest.mark.parametrize("kind", ["udp", "ros2"])
def test_collected_hardware_data_is_a_1ms_dataset_with_the_robots_timestamps(
    kind: str, emulator, registry: Path, tmp_path: Path
) -> None:
    _em, transport = emulator(kind, f"collect_{kind}", jitter_s=0.001)
    plant = hardware(transport, registry, watchdog_s=1.0)
    try:
        ds = collect_dataset(plant, 2, 1.0, seed=4, settle_s=0.2)
    finally:
        plant.close()
    assert "safety_stop" not in ds.metadata
    assert len(ds.runs) == 2
    for run in ds.runs:
        assert run.x_true is None  # a robot has no ground truth
        np.testing.assert_allclose(np.diff(run.t), 1e-3, atol=1e-9)
        assert run.t[-1] == pytest.approx(1.0, abs=2e-3)
        assert np.all(run.u >= 8) and np.all(run.u <= 400)
        assert np.all(np.isfinite(run.x))
        assert len(np.unique(run.u, axis=0)) >= 2  # the square waves switched
    # what came over the network is the emulated plant's response: replaying the recorded commands on the same
    # analytical plant in process, from the recorded initial state, gives the same angles (up to the link's
    # latency of a few ms)
    run = ds.runs[1]
    sim = AnalyticalPlant(record=False)
    sim.reset(run.x[0])
    q = np.array([sim.step(u, 1e-3).x[6:8] for u in run.u[:-1]])
    err = np.abs(q - run.x[1:, 6:8])
    assert np.sqrt(np.mean(err**2)) < 0.03 and err.max() < 0.15
    assert np.ptp(run.x[:, 6:8]) > 0.1  # and it did move
    st = ds.metadata["link"]
    assert st["states"] > 600 and st["link"]["rejected_total"] == 0
    out = save_dataset(ds, tmp_path / "hw")
    again = load_dataset(out)
    np.testing.assert_array_equal(again.runs[1].x, ds.runs[1].x)
    assert again.metadata["plant"]["kind"] == "hardware"


def test_error_model_trains_on_collected_hardware_data(emulator, registry: Path) -> None:
    from core.learning.train import train_error
    from core.physics.model import AnalyticalStepModel
    from core.physics.params import JointParams

    _em, transport = emulator("udp", "train")
    plant = hardware(transport, registry, watchdog_s=1.0)
    try:
        ds = collect_dataset(plant, 2, 1.0, seed=5, settle_s=0.2)
    finally:
        plant.close()
    small = {"stages": [{"horizon": 3, "epochs": 1}], "windows_per_epoch": 64, "val_windows": 16}
    res = train_error(ds, AnalyticalStepModel(JointParams()), preset="smoke", seed=0, overrides=small)
    assert res.metadata["dataset"]["plant"]["kind"] == "hardware"
    assert res.metadata["dataset"]["runs"] == 2
    assert np.isfinite(res.history[-1]["loss"])
    x = np.tile(ds.runs[0].x[0], (3, 1))
    import torch

    nxt = res.model.step(torch.tensor(x, dtype=torch.float32), torch.full((3, 4), 100.0))
    assert nxt.shape == (3, 8) and torch.all(torch.isfinite(nxt))


def _warm_up(ctrl: NEMPC) -> None:
    """One controller step before the run, as a lab would: the first call allocates and is slow."""
    x0 = np.zeros(8)
    x0[:4] = 8.0
    ctrl.reset(x0)
    ctrl.step(x0, np.zeros(8))


@pytest.mark.parametrize("kind", ["udp", "ros2"])
def test_closed_loop_nempc_runs_in_real_time_through_the_network(
    kind: str, emulator, registry: Path, dlmpc_dir: Path
) -> None:
    em, transport = emulator(kind, f"loop_{kind}")
    plant = hardware(transport, registry, watchdog_s=1.0)
    model = load_dlmpc(dlmpc_dir, with_error=False)
    ctrl = NEMPC(model, NEMPCConfig(population=64, horizon=5, control_dt=0.02, seed=0))
    ref = StepReference([[0.4, -0.3], [-0.2, 0.3]], hold_s=0.6)
    _warm_up(ctrl)
    try:
        w0 = time.monotonic()
        res = run_closed_loop(plant, ctrl, ref, duration_s=1.2, control_dt=0.02, mode="realtime")
        wall, slip = time.monotonic() - w0, em.slip_s
    finally:
        plant.close()
    assert "safety_stop" not in res.meta
    n = len(res.t)
    # One row per 50 Hz tick of the lab's wall clock, less the periods lost to deadline misses on a busy machine,
    # until 1.2 s of the robot's clock: 61 rows at most where the robot keeps up. The robot here is an emulator in
    # this process; where it falls behind (its clock slips, its states arrive late) the run takes more wall time,
    # never more than one row per tick of it.
    assert 2 <= n <= max(61, math.floor(wall / 0.02) + 1), (n, wall, slip)
    if n < 55:  # periods went missing: the deadline statistics say so
        assert res.metrics["deadline_misses"] > 0 or res.metrics["hw_deadline_misses"] > 0
    assert res.x_true is None and res.meta["scored_on"] == "measured"
    assert res.meta["plant"]["kind"] == "hardware"
    # the commands the emulator received are the controller's, through the safety layer
    got = np.array([r["p_ref"] for r in em.received])
    assert len(got) >= n and np.all(got >= 8) and np.all(got <= 400)
    assert any(np.allclose(np.clip(u, 8, 400), g, atol=1e-9) for u in res.u[-5:] for g in got[-40:])
    m = res.metrics
    for key in (
        "hw_latency_median_ms",
        "hw_latency_p99_ms",
        "hw_deadline_misses",
        "hw_state_interval_p99_ms",
    ):
        assert key in m and np.isfinite(m[key])
    assert m["hw_latency_median_ms"] <= m["hw_latency_p99_ms"]
    assert em.latencies().size > 0  # the emulator matched commands to the states they answer


def test_closed_loop_keeps_its_rows_when_the_robot_dies(emulator, registry: Path, dlmpc_dir: Path) -> None:
    em, transport = emulator("udp", "loop_dies")
    plant = hardware(transport, registry, watchdog_s=0.3)
    model = load_dlmpc(dlmpc_dir, with_error=False)
    ctrl = NEMPC(model, NEMPCConfig(population=32, horizon=3, control_dt=0.02, seed=0))
    ref = StepReference([[0.3, 0.0]], hold_s=5.0)
    _warm_up(ctrl)
    frames: list[dict] = []

    def on_frame(f: dict) -> None:
        frames.append(f)
        if len(frames) == 10:
            em.stop()  # the robot goes silent mid-run

    try:
        res = run_closed_loop(
            plant, ctrl, ref, duration_s=5.0, control_dt=0.02, mode="realtime", on_frame=on_frame
        )
    finally:
        plant.close()
    assert res.meta["safety_stop"]["kind"] == "watchdog"
    assert 10 <= len(res.t) < 250  # the rows up to the stop are all there
    assert np.all(np.isfinite(res.x_meas))
    assert plant.last_sent is not None and plant.last_sent.p_ref == (8.0,) * 4


def test_reproduce_collects_its_rig_data_from_a_hardware_plant_spec(
    emulator, registry: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The pipeline's data step with ``rig={"plant": "hardware", ...}``: the plant from the factory, the data
    from :func:`collect_dataset`. The e-stop registry comes from the environment, never from the spec."""
    from core.experiments.reproduce import make_dataset
    from core.experiments.spec import build_plant

    monkeypatch.setenv("SOFTMPC_HARDWARE_REGISTRY", str(registry))
    _em, transport = emulator("udp", "reproduce")
    spec = {"plant": "hardware", "transport": transport.model_dump(), "safety": {"watchdog_s": 1.0}}
    probe = build_plant(spec)
    assert probe.kind == "hardware"
    probe.close()
    ds = make_dataset(spec, 1, 0.6, seed=2)
    assert len(ds.runs) == 1 and ds.runs[0].x_true is None
    assert ds.metadata["plant"]["kind"] == "hardware"
    np.testing.assert_allclose(np.diff(ds.runs[0].t), 1e-3, atol=1e-9)


@pytest.mark.parametrize("spec", [{"plant": "rig"}, {"plant": "learned"}])
def test_the_emulator_serves_the_rig_and_the_learned_plant(
    spec: dict, registry: Path, dlmpc_dir: Path
) -> None:
    """The rig's own irregular sensor samples go out as they are; the learned plant (0.02 s steps) is still
    served at the state rate, its state held between steps."""
    from core.experiments.spec import build_plant
    from core.hardware.emulator import EmulatorConfig, RobotEmulator
    from core.hardware.transport import UdpConfig

    if spec["plant"] == "learned":
        spec = {**spec, "model": {"kind": "bundle", "path": str(dlmpc_dir)}}
    em = RobotEmulator(build_plant(spec), EmulatorConfig(transport=UdpConfig(host="127.0.0.1", port=0)))
    address = em.start()
    plant = hardware(UdpConfig(host="127.0.0.1", port=address["port"]), registry, watchdog_s=1.0)
    try:
        plant.reset()
        for _ in range(75):  # 1.5 s: > 50 states even where a loaded machine's emulator lags its 400 Hz
            plant.step(np.array([250.0, 8.0, 8.0, 8.0]), 0.02)
        got = plant.received()
    finally:
        plant.close()
        em.stop()
    dt = np.diff(got[:, 1])
    assert len(got) > 50 and np.all(dt > 0)
    assert np.median(dt) < 0.004  # ≈400 Hz in robot time, whatever the plant's own step
    assert plant.measure().x[6] > 0.05  # p1 > p2 bends toward +u
    if spec["plant"] == "rig":
        assert len(np.unique(np.round(dt, 6))) > 3  # the rig's jittered sample times, not a fixed grid
