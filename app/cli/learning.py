"""CLI of the learned models: ``softmpc train surrogate|error``, ``softmpc evaluate``, ``softmpc bench learning``."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import typer

from app.cli.common import bench, fail, parse_json

train_app = typer.Typer(help="Train the learned models (N_sim, N_err).", no_args_is_help=True)

PRESETS = ("smoke", "quick", "paper")


class _Bar:
    """Renders core.progress events as a tqdm bar with the latest metrics."""

    def __init__(self, desc: str) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=1000, desc=desc, unit="‰", leave=True, dynamic_ncols=True)

    def __call__(self, ev: Any) -> None:
        self.bar.n = round(ev.fraction * 1000)
        post = {k: f"{v:.4g}" for k, v in ev.metrics.items() if k in ("epoch", "loss", "val_loss")}
        if ev.eta_s is not None:
            post["eta"] = f"{ev.eta_s:.0f}s"
        self.bar.set_postfix(post, refresh=False)
        self.bar.set_description(ev.message[:40] or self.bar.desc, refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()


def _load_dataset(path: Path) -> Any:
    from core.data.format import load_dataset

    if not path.is_dir():
        fail(f"--dataset: {path} is not a directory")
    try:
        ds = load_dataset(path)
    except (FileNotFoundError, ValueError, KeyError) as exc:
        fail(f"--dataset: {exc}")
    ds.metadata.setdefault("id", path.name)
    ds.metadata["path"] = str(path.resolve())
    return ds


def _common_options(
    preset: str, overrides: str | None, device: str, threads: int | None
) -> tuple[dict[str, Any] | None, str]:
    """Validate the options both train commands share; returns (--set overrides, device)."""
    _check_preset(preset)
    ov = parse_json("--set", overrides)
    if ov is not None and not isinstance(ov, dict):
        fail("--set: expected a JSON object")
    dev = _device(device)
    _threads(threads)
    return ov, dev


def _check_preset(preset: str) -> None:
    if preset not in PRESETS:
        fail(f"--preset: {preset!r} is not one of {', '.join(PRESETS)}")


def _threads(threads: int | None) -> None:
    if threads is not None:
        import torch

        if threads < 1:
            fail("--threads: must be >= 1")
        torch.set_num_threads(threads)


def _device(device: str) -> str:
    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        fail(f"--device: {device} requested but CUDA is not available")
    if not (device == "cpu" or device.startswith("cuda")):
        fail(f"--device: {device!r} is not cpu or cuda[:N]")
    return device


def _report(out: Path, metrics: dict[str, Any]) -> None:
    keys = [
        k
        for k in metrics
        if k.startswith(("val_angle", "base_val_angle", "train_sample", "wall", "val_ratio"))
    ]
    typer.echo(json.dumps({"bundle": str(out), **{k: metrics[k] for k in keys}}, indent=2))


HISTORY_OPTION = typer.Option(
    None,
    "--history",
    help="State-history input: the net takes the last K states (1 = the paper; default: the preset's).",
)


def _check_history(history: int | None) -> None:
    if history is not None and not 1 <= history <= 10:
        fail("--history: must be in 1..10")


DATA_DIR_OPTION = typer.Option(
    None, "--data-dir", help="records database and artifacts [env SOFTMPC_DATA_DIR, default ./var]"
)


def _train_and_save(
    kind: str,
    train: Any,
    *,
    out: Path,
    params: dict[str, Any],
    seed: int,
    data_dir: Path | None,
    extra_meta: Any = None,
) -> None:
    """Run ``train(progress)`` with a progress bar inside a model record; save the bundle to ``out``.

    Bad overrides (pydantic) and bad data (ValueError) exit with code 2; the record then says failed.
    """
    from pydantic import ValidationError

    from app.db.recording import record
    from core.learning.bundle import save_bundle

    bar = _Bar("N_sim" if kind == "surrogate" else "N_err")
    with record("model", params=params, seed=seed, data_dir=data_dir, artifact_dir=out,
                name=f"{kind}-{params.get('preset')}-seed{seed}") as rec:  # fmt: skip
        try:
            res = train(bar)
        except ValidationError as exc:
            bar.close()
            err = exc.errors()[0]
            fail(f"--set: {'.'.join(str(p) for p in err['loc'])}: {err['msg']}")
        except ValueError as exc:
            bar.close()
            fail(str(exc))
        bar.close()
        meta = {**res.metadata, "metrics": res.metrics, "history": res.history}
        if extra_meta is not None:
            meta.update(extra_meta(res))
        save_bundle(res.model, out, meta)
        rec.set(kind=kind)
        rec.set_metrics({k: v for k, v in res.metrics.items() if isinstance(v, int | float)})
        for key in ("loss", "val_loss"):
            pts = [(float(h["epoch"]), float(h[key])) for h in res.history if key in h and "epoch" in h]
            if pts:
                rec.add_series(key, pts)
    _report(out, res.metrics)


@train_app.command("surrogate")
def train_surrogate_cmd(
    dataset: Path = typer.Option(
        ..., "--dataset", help="Dataset directory (simulated runs, core.data.format)."
    ),
    out: Path = typer.Option(..., "--out", help="Bundle directory to write."),
    preset: str = typer.Option("quick", "--preset", help="smoke | quick | paper"),
    seed: int = typer.Option(0, "--seed"),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda[:N]"),
    overrides: str | None = typer.Option(
        None, "--set", help="JSON object of TrainConfig fields to override."
    ),
    threads: int | None = typer.Option(None, "--threads", help="torch CPU threads."),
    history: int | None = HISTORY_OPTION,
    data_dir: Path | None = DATA_DIR_OPTION,
) -> None:
    """Train the surrogate N_sim on simulated runs (Algorithm 1), write a bundle and record it."""
    from core.learning.train import train_surrogate

    ov, dev = _common_options(preset, overrides, device, threads)
    _check_history(history)
    ds = _load_dataset(dataset)
    params = {"kind": "surrogate", "dataset": str(dataset), "preset": preset, "seed": seed, "device": dev,
              "overrides": ov, "history": history}  # fmt: skip
    _train_and_save(
        "surrogate",
        lambda bar: train_surrogate(
            ds, preset=preset, seed=seed, device=dev, progress=bar, overrides=ov, state_history=history
        ),
        out=out,
        params=params,
        seed=seed,
        data_dir=data_dir,
    )


@train_app.command("error")
def train_error_cmd(
    dataset: Path = typer.Option(..., "--dataset", help="Dataset directory (rig runs, core.data.format)."),
    base: str = typer.Option(
        ..., "--base", help="Surrogate bundle directory, or 'analytical' for the hybrid."
    ),
    out: Path = typer.Option(..., "--out", help="Bundle directory to write."),
    preset: str = typer.Option("quick", "--preset", help="smoke | quick | paper"),
    seed: int = typer.Option(0, "--seed"),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda[:N]"),
    overrides: str | None = typer.Option(
        None, "--set", help="JSON object of TrainConfig fields to override."
    ),
    params: str | None = typer.Option(None, "--params", help="JSON JointParams for --base analytical."),
    threads: int | None = typer.Option(None, "--threads", help="torch CPU threads."),
    history: int | None = HISTORY_OPTION,
    data_dir: Path | None = DATA_DIR_OPTION,
) -> None:
    """Train the error network N_err on rig runs on top of a frozen base (Algorithm 2), write and record a bundle."""
    from pydantic import ValidationError

    from core.learning.bundle import base_reference
    from core.learning.loader import load_model
    from core.learning.networks import StepModel
    from core.learning.train import train_error

    ov, dev = _common_options(preset, overrides, device, threads)
    _check_history(history)
    base_model: Any
    if base == "analytical":
        try:
            ref = _model_ref({"kind": "analytical", "params": parse_json("--params", params) or {}})
        except (ValidationError, TypeError) as exc:
            fail(f"--params: {exc}".splitlines()[0])
        base_model = load_model(ref)
    else:
        bp = Path(base)
        try:
            base_model = load_model(_model_ref({"kind": "bundle", "path": str(bp)}))
        except (FileNotFoundError, ValueError, KeyError) as exc:
            fail(f"--base: {exc}")
        if not isinstance(base_model, StepModel) or base_model.kind != "surrogate":
            fail(f"--base: {bp} is not a surrogate bundle")
    ds = _load_dataset(dataset)
    is_surrogate_base = isinstance(base_model, StepModel) and base_model.kind == "surrogate"
    kind = "combined" if is_surrogate_base else "hybrid"  # N_err on N_sim, or on the analytical model
    record_params = {"kind": kind, "dataset": str(dataset), "base": base, "preset": preset, "seed": seed,
              "device": dev, "overrides": ov, "params": parse_json("--params", params),
              "history": history}  # fmt: skip
    _train_and_save(
        kind,
        lambda bar: train_error(
            ds,
            base_model,
            preset=preset,
            seed=seed,
            device=dev,
            progress=bar,
            overrides=ov,
            state_history=history,
        ),
        out=out,
        params=record_params,
        seed=seed,
        data_dir=data_dir,
        extra_meta=(lambda _res: {"base": base_reference(base_model, base)}) if is_surrogate_base else None,
    )


#: Evaluation command sets (section 2.5): random steps (Figs. 4–6), sines and ramps (Fig. 7).
EVAL_SIGNALS: dict[str, dict[str, Any]] = {
    "steps": {"kind": "square", "hold_min": 1.0, "hold_max": 4.0},
    "sines": {
        "kind": "sine",
        "offset": [204, 204, 204, 204],
        "amplitude": [150, -150, 120, -120],
        "frequency": [0.25, 0.25, 0.15, 0.15],
    },
    "ramps": {"kind": "triangle", "low": 30, "high": 370, "period": 8.0, "phase": [0.0, 0.5, 0.25, 0.75]},
}


def _model_ref(data: dict[str, Any]) -> Any:
    """A :data:`core.learning.loader.ModelRef` from its JSON (raises pydantic's ValidationError)."""
    from pydantic import TypeAdapter

    from core.learning.loader import ModelRef

    return TypeAdapter(ModelRef).validate_python(data)


def _load_models(spec: str, guards_ablation: bool) -> dict[str, Any]:
    from core.learning.loader import load_model, parse_model_text
    from core.learning.networks import StepModel

    models: dict[str, Any] = {}
    for item in (s.strip() for s in spec.split(",") if s.strip()):
        name, _, path = item.partition("=") if "=" in item else (None, "", item)
        ref = _model_ref(parse_model_text(path))
        if ref.kind == "analytical":
            models[name or "analytical"] = load_model(ref)
            continue
        p = Path(path)
        try:
            m = load_model(ref)
        except (FileNotFoundError, ValueError, KeyError) as exc:
            fail(f"--models: {exc}")
        label = name or (m.kind if isinstance(m, StepModel) else p.name)
        if label in models:
            label = f"{label}:{p.name}"
        models[label] = m
        if guards_ablation and isinstance(m, StepModel):
            models[f"{label} (no guards)"] = m.with_guards(not m.guards.enabled)
    if not models:
        fail("--models: no model given")
    return models


def evaluate_cmd(
    models: str = typer.Option(
        ...,
        "--models",
        help="Comma-separated bundle dirs ([name=]DIR), 'analytical', or the paper's dlmpc dir.",
    ),
    out: Path = typer.Option(..., "--out", help="Directory for summary.json and the figures."),
    plant: str = typer.Option("analytical", "--plant", help="analytical | rig: the plant giving the truth."),
    rig: str | None = typer.Option(None, "--rig", help="JSON RigConfig fields for --plant rig."),
    dataset: Path | None = typer.Option(
        None, "--dataset", help="Held-out runs to use instead of fresh ones."
    ),
    runs: int = typer.Option(3, "--runs", help="Fresh runs per command set."),
    duration: float = typer.Option(20.0, "--duration", help="Seconds per fresh run."),
    seed: int = typer.Option(
        1000, "--seed", help="Seed of the fresh runs (keep it apart from training seeds)."
    ),
    guards_ablation: bool = typer.Option(
        False, "--guards-ablation", help="Also score each model without guards."
    ),
    threads: int | None = typer.Option(None, "--threads", help="torch CPU threads."),
) -> None:
    """Open-loop comparison of models against a plant's ground truth (section 2.5): summary.json and PNGs."""
    from core.learning.data import plant_runs
    from core.learning.evaluate import evaluate_models

    if plant not in ("analytical", "rig"):
        fail(f"--plant: {plant!r} is not analytical or rig")
    rig_cfg = parse_json("--rig", rig)
    if rig_cfg is not None and not isinstance(rig_cfg, dict):
        fail("--rig: expected a JSON object")
    if runs < 1 or duration <= 2.0:
        fail("--runs/--duration: need at least one run longer than 2 s")
    _threads(threads)
    loaded = _load_models(models, guards_ablation)
    sets: dict[str, Any]
    if dataset is not None:
        sets = {"dataset": list(_load_dataset(dataset).runs)}
    else:
        sets = {}
        for name, sig in EVAL_SIGNALS.items():
            try:
                sets[name] = plant_runs(plant, runs, duration, seed, signal=sig, rig=rig_cfg)
            except ImportError as exc:
                fail(f"--plant: {plant} runs need the physics package ({exc})")
            except ValueError as exc:
                fail(f"--rig: {exc}")
    t0 = time.perf_counter()
    summary = evaluate_models(loaded, sets, out, truth=True)
    typer.echo(
        json.dumps({"out": str(out), "seconds": round(time.perf_counter() - t0, 2), **summary}, indent=2)
    )


def bench_learning(
    bundle: Path | None = typer.Option(
        None, "--bundle", help="A bundle to time (default: fresh quick-size nets)."
    ),
    population: int = typer.Option(1500, "--population"),
    steps: int = typer.Option(5, "--steps", help="Model steps per rollout (NEMPC horizon)."),
    repeats: int = typer.Option(20, "--repeats"),
    train_batch: int = typer.Option(128, "--train-batch", help="Windows per timed training step."),
    train_horizon: int = typer.Option(20, "--train-horizon", help="Rollout steps per timed training step."),
    threads: int | None = typer.Option(None, "--threads"),
) -> None:
    """Inference (rollouts of a population) and training (rollout forward + backward) speed in samples·steps/s,
    with the paper-size net as the baseline in the same run."""
    from core.learning.bench import bench_models

    if min(population, steps, repeats, train_batch, train_horizon) < 1:
        fail("--population/--steps/--repeats/--train-batch/--train-horizon: must be >= 1")
    _threads(threads)
    res = bench_models(
        bundle, population, steps, repeats, train_batch=train_batch, train_horizon=train_horizon
    )
    typer.echo(json.dumps(res, indent=2))


def register(cli: typer.Typer) -> None:
    """Add this area's commands to ``cli``."""
    cli.add_typer(train_app, name="train")
    cli.command("evaluate")(evaluate_cmd)
    bench.command("learning")(bench_learning)
