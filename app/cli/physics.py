"""CLI commands of the physics area: ``simulate``, ``dataset generate`` and ``bench sim``."""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import typer
from pydantic import ValidationError

from app.cli.common import bench, fail, parse_json
from core.state import P_MAX, P_MIN, default_x0

dataset_app = typer.Typer(
    help="Datasets: generate runs from the analytical model or the rig.", no_args_is_help=True
)


def _validation_message(option: str, exc: ValidationError) -> str:
    err = exc.errors()[0]
    loc = ".".join(str(x) for x in err["loc"])
    return f"{option}: {loc}: {err['msg']}"


def _vector(option: str, value: Any, n: int) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n:
        fail(f"{option}: expected a list of {n} numbers")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        fail(f"{option}: expected a list of {n} numbers")
    if not np.all(np.isfinite(arr)):
        fail(f"{option}: values must be finite (no NaN or infinity)")
    return arr


def _commands(text: str, steps: int) -> np.ndarray:
    raw = parse_json("--u", text)
    if isinstance(raw, list) and raw and all(isinstance(r, list) for r in raw):
        if len(raw) != steps:
            fail(f"--u: a list of commands must have one 4-vector per step ({steps}), got {len(raw)}")
        u = np.stack([_vector(f"--u[{i}]", r, 4) for i, r in enumerate(raw)])
    else:
        u = np.tile(_vector("--u", raw, 4), (steps, 1))
    bad = np.argwhere((u < P_MIN) | (u > P_MAX))
    if len(bad):
        i, j = bad[0]
        fail(f"--u: command {u[i, j]:g} kPa (step {i}, chamber {j + 1}) outside {P_MIN:g}–{P_MAX:g} kPa")
    return u


def _x0(text: str | None) -> np.ndarray:
    if text is None:
        return default_x0()
    x = _vector("--x0", parse_json("--x0", text), 8)
    if np.any(x[:4] < 0) or np.any(x[:4] > 600):
        fail("--x0: pressures must lie in 0–600 kPa")
    if np.any(np.abs(x[6:]) > math.pi):
        fail("--x0: angles must lie within ±π rad")
    return x


def _make(plant: str, params: dict[str, Any], dt: float, seed: int) -> Any:
    import core.experiments.spec  # noqa: F401 - registers every plant kind (the learned plant, the robot)
    from app.cli.control import DEFAULT_DLMPC
    from core.plants.registry import PlantContext
    from core.plants.simulate import make_simulation_plant

    try:
        return make_simulation_plant(plant, params, dt, seed, context=PlantContext(paper_dir=DEFAULT_DLMPC))
    except ValidationError as exc:
        fail(_validation_message("--params", exc))
    except FileNotFoundError as exc:
        fail(f"--params: {exc}")
    except ValueError as exc:
        msg = str(exc)
        fail(f"--{msg}" if msg.startswith("dt:") else f"--params: {msg}")
    except (KeyError, RuntimeError) as exc:
        fail(f"--params: {exc}")


def simulate(
    plant: str = typer.Option(..., "--plant", help="analytical | rig | learned"),
    params: str | None = typer.Option(None, "--params", help="JSON object of parameter overrides"),
    x0: str | None = typer.Option(
        None, "--x0", help="JSON list of 8 numbers (default: 8 kPa, at rest, straight)"
    ),
    u: str = typer.Option(
        ..., "--u", help="JSON 4-vector held for all steps, or a list of `steps` 4-vectors"
    ),
    dt: float = typer.Option(..., "--dt", help="output step (s)"),
    steps: int = typer.Option(..., "--steps", help="number of steps"),
    seed: int = typer.Option(
        0, "--seed", help="seed of every random draw (rig sensors, learned-plant noise)"
    ),
    truth: bool = typer.Option(False, "--truth", help="report the rig's true state instead of its sensors"),
) -> None:
    """Simulate a plant; print JSON {"t", "x", "state_names", "units"} (x: steps + 1 rows, x0 first)."""
    if plant not in ("analytical", "rig", "learned"):
        fail(f"--plant: unknown plant {plant!r} (analytical, rig or learned)")
    if not (math.isfinite(dt) and 0 < dt <= 10):
        fail("--dt: must be in (0, 10] s")
    if not 1 <= steps <= 1_000_000:
        fail("--steps: must be in 1–1000000")
    p = parse_json("--params", params, {})
    if not isinstance(p, dict):
        fail("--params: expected a JSON object")
    cmds = _commands(u, steps)
    x_init = _x0(x0)
    pl = _make(plant, p, dt, seed)
    from core.plants.simulate import simulate_open_loop

    try:
        result = simulate_open_loop(pl, x_init, cmds, dt, seed=seed, truth=truth)
    except ValueError as exc:
        fail(f"--x0: {exc}")
    typer.echo(json.dumps(result))


@dataset_app.command("generate")
def dataset_generate(
    plant: str = typer.Option(..., "--plant", help="analytical | rig"),
    preset: str = typer.Option("smoke", "--preset", help="smoke | quick | paper"),
    runs: int | None = typer.Option(None, "--runs", help="override the preset's number of runs"),
    duration: float | None = typer.Option(None, "--duration", help="override the preset's run length (s)"),
    seed: int = typer.Option(0, "--seed"),
    rig: str | None = typer.Option(None, "--rig", help="JSON object of RigConfig fields (rig only)"),
    signal: str | None = typer.Option(None, "--signal", help="JSON signal spec (core.signals)"),
    out: Path | None = typer.Option(
        None, "--out", help="output directory (default: the record's artifact directory under DATA_DIR)"
    ),
    data_dir: Path | None = typer.Option(
        None, "--data-dir", help="records database and artifacts [env SOFTMPC_DATA_DIR, default ./var]"
    ),
) -> None:
    """Generate a dataset with a progress bar; record it in the database; print a JSON summary."""
    from core.data.format import save_dataset
    from core.data.generate import generate_dataset
    from core.data.presets import DATASET_PRESETS, preset_size
    from core.signals import SignalError

    if plant not in ("analytical", "rig"):
        fail(f"--plant: unknown plant {plant!r} (analytical or rig)")
    if preset not in DATASET_PRESETS:
        fail(f"--preset: unknown preset {preset!r} (one of {', '.join(DATASET_PRESETS)})")
    n_runs, dur = preset_size(preset, plant)
    if runs is not None:
        if not 1 <= runs <= 1000:
            fail("--runs: must be in 1–1000")
        n_runs = runs
    if duration is not None:
        if not (math.isfinite(duration) and 0 < duration <= 3600):
            fail("--duration: must be in (0, 3600] s")
        dur = duration
    rig_opts = parse_json("--rig", rig, None)
    if rig_opts is not None:
        if not isinstance(rig_opts, dict):
            fail("--rig: expected a JSON object")
        if plant != "rig":
            fail("--rig: only for --plant rig")
        from core.plants.rig import RigConfig

        try:
            RigConfig(**rig_opts)
        except ValidationError as exc:
            fail(_validation_message("--rig", exc))
    sig = parse_json("--signal", signal, None)
    if sig is not None and not isinstance(sig, dict):
        fail("--signal: expected a JSON object")
    from tqdm import tqdm

    from core.progress import ProgressEvent

    bar = tqdm(total=1000, desc=f"{plant} {n_runs}×{dur:g} s", unit="‰", leave=False)

    def on_progress(ev: ProgressEvent) -> None:
        bar.n = int(ev.fraction * 1000)
        bar.refresh()

    from app.db.recording import record

    params = {"plant": plant, "preset": preset, "runs": n_runs, "duration_s": dur, "seed": seed,
              "rig": rig_opts, "signal": sig}  # fmt: skip
    t0 = time.perf_counter()
    with record("dataset", params=params, seed=seed, data_dir=data_dir, artifact_dir=out,
                name=f"{plant}-{preset}-seed{seed}") as rec:  # fmt: skip
        try:
            ds = generate_dataset(plant, n_runs, dur, seed, signal=sig, rig=rig_opts, progress=on_progress)
        except SignalError as exc:
            bar.close()
            fail(f"--signal: {exc}")
        except ValueError as exc:
            bar.close()
            fail(str(exc))
        bar.close()
        gen_s = time.perf_counter() - t0
        ds.metadata["preset"] = preset
        path = save_dataset(ds, rec.artifact_dir)
        summary = {
            "out": str(path),
            "record_id": rec.id,
            "plant": plant,
            "runs": n_runs,
            "duration_s": dur,
            "samples": ds.n_samples,
            "generate_s": round(gen_s, 2),
            "total_s": round(time.perf_counter() - t0, 2),
        }
        rec.set_metrics({"samples": ds.n_samples, "generate_s": round(gen_s, 2)})
        rec.set(plant=plant, runs=n_runs, duration_s=dur)
    typer.echo(json.dumps(summary))


def bench_sim(
    runs: int = typer.Option(12, "--runs"),
    duration: float = typer.Option(250.0, "--duration", help="seconds per run (the paper: 12 × 250 s)"),
    baseline_s: float = typer.Option(
        2.0, "--baseline-seconds", help="simulated seconds of the per-step loop"
    ),
) -> None:
    """Time the paper's analytical dataset (segmented batched RK4) against a plain per-step loop over the same
    numpy kernel (batched over the runs), measured in the same run; wall and CPU seconds."""
    import torch

    from core.data.generate import generate_dataset
    from core.physics.params import JointParams
    from core.physics.simulate import simulate_continuous, simulate_segmented
    from core.signals import make_signal

    if runs < 1 or not duration > 0 or not baseline_s > 0:
        fail("--runs/--duration/--baseline-seconds: must be positive")
    steps = runs * round(duration / 1e-3)
    t0, c0 = time.perf_counter(), time.process_time()
    generate_dataset("analytical", runs, duration, 0)
    fast_s, fast_cpu = time.perf_counter() - t0, time.process_time() - c0
    # baseline: the same model stepped once per 1 ms in a plain Python loop (batched over the runs)
    n_base = round(baseline_s / 1e-3)
    t = 1e-3 * np.arange(n_base)
    u = np.stack([make_signal(None, baseline_s, s)(t) for s in range(runs)])
    x0 = np.tile(default_x0(), (runs, 1))
    t1, c1 = time.perf_counter(), time.process_time()
    cont = simulate_continuous(JointParams(), x0, u, backend="numpy")  # the same kernel, one step at a time
    base_s, base_cpu = time.perf_counter() - t1, time.process_time() - c1
    base_rate = runs * n_base / base_s
    seg = simulate_segmented(JointParams(), x0, u, segment_s=0.5)  # default warm-up
    agree = np.abs(seg - cont).max(axis=(0, 1))
    result = {
        "dataset": f"analytical {runs} × {duration:g} s at 1 kHz",
        "rk4_steps": steps,
        "seconds": round(fast_s, 2),
        "steps_per_s": round(steps / fast_s),
        "baseline_per_step_loop_steps_per_s": round(base_rate),
        "baseline_extrapolated_s": round(steps / base_rate, 1),
        "speedup": round(steps / fast_s / base_rate, 1),
        "cpu_seconds": round(fast_cpu, 2),
        "baseline_extrapolated_cpu_s": round(base_cpu * steps / (runs * n_base), 1),
        "speedup_cpu": round(base_cpu * steps / (runs * n_base) / max(fast_cpu, 1e-9), 1),
        "load_average_1min": round(os.getloadavg()[0], 1),
        "segmented_vs_continuous_max_abs": {
            "pressure_kpa": float(agree[:4].max()),
            "velocity_rad_s": float(agree[4:6].max()),
            "angle_rad": float(agree[6:].max()),
        },
        "torch_threads": torch.get_num_threads(),
        "note": "timings on a shared machine; compare the ratio",
    }
    typer.echo(json.dumps(result))


def register(cli: typer.Typer) -> None:
    """Add this area's commands to ``cli``."""
    cli.command("simulate")(simulate)
    cli.add_typer(dataset_app, name="dataset")
    bench.command("sim")(bench_sim)
