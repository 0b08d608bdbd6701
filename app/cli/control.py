"""CLI commands of the control area: ``experiment``, ``reproduce`` and ``bench nempc``."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, get_args

import typer
from pydantic import ValidationError

from app.cli.common import bench, fail, parse_json
from core.progress import ProgressCallback, ProgressEvent

DEFAULT_DLMPC = Path(__file__).resolve().parents[3] / "shared" / "data" / "dlmpc"


@contextmanager
def _progress_bar(desc: str) -> Iterator[ProgressCallback]:
    """A tqdm bar on stderr fed by ProgressEvents."""
    from tqdm import tqdm

    bar = tqdm(
        total=1000, desc=desc, file=sys.stderr, unit="‰", leave=True, dynamic_ncols=True, mininterval=0.5
    )

    def cb(ev: ProgressEvent) -> None:
        bar.set_postfix_str(ev.message[:60], refresh=False)
        bar.update(int(ev.fraction * 1000) - bar.n)  # redraws at most every mininterval

    try:
        yield cb
    finally:
        bar.close()


def _first_error(exc: ValidationError) -> str:
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err["loc"]) or "value"
    return f"{loc}: {err['msg']}"


def _int_list(option: str, text: str, *, allow_default: bool) -> list[int | None]:
    """``"0,3"`` → [0, 3]; with ``allow_default``, ``default`` stands for None (the default robot)."""
    out: list[int | None] = []
    for part in text.split(","):
        part = part.strip()
        if allow_default and part in ("default", "none"):
            out.append(None)
            continue
        try:
            value = int(part)
        except ValueError:
            fail(f"{option}: {part!r} is not an integer (give e.g. 0,1)")
        if not 0 <= value <= 2**31 - 1:
            fail(f"{option}: {value} is not in 0..2147483647")
        out.append(value)
    return out


def experiment_spec_from_options(
    spec_file: Path | None,
    plant: str | None,
    model: str | None,
    reference: str | None,
    planner: str | None,
    duration: float | None,
    mode: str | None,
    preview: bool | None,
    seed: int | None,
    planning: str | None = None,
) -> Any:
    """The :class:`~core.experiments.spec.ExperimentSpec` of ``--spec FILE`` with the convenience flags on top
    (each flag replaces its field). Exits 2 with one line naming the field on bad input."""
    from core.experiments.spec import ExperimentSpec
    from core.learning.loader import parse_model_text

    data: dict[str, Any] = {}
    if spec_file is not None:
        try:
            text = spec_file.read_text()
        except OSError as exc:
            fail(f"--spec: cannot read {spec_file}: {exc.strerror}")
        data = parse_json("--spec", text)
        if not isinstance(data, dict):
            fail("--spec: must be a JSON object (an ExperimentSpec)")
    for option, key, value in (("--plant", "plant", plant), ("--reference", "reference", reference),
                               ("--planner", "planner", planner)):  # fmt: skip
        if value is not None:
            obj = parse_json(option, value)
            if not isinstance(obj, dict):
                fail(f"{option}: must be a JSON object")
            data[key] = obj
    if model is not None:
        data["model"] = (
            parse_json("--model", model) if model.lstrip().startswith("{") else parse_model_text(model)
        )
    for key, val in (("duration_s", duration), ("mode", mode), ("preview", preview), ("seed", seed),
                     ("planning", planning)):  # fmt: skip
        if val is not None:
            data[key] = val
    try:
        return ExperimentSpec.model_validate(data)
    except ValidationError as exc:
        fail(spec_error(exc))


#: The flag that sets each top-level field of an ExperimentSpec.
SPEC_OPTIONS = {"plant": "--plant", "model": "--model", "planner": "--planner", "reference": "--reference",
                "duration_s": "--duration", "mode": "--mode", "preview": "--preview", "seed": "--seed",
                "planning": "--planning"}  # fmt: skip


def spec_error(exc: ValidationError) -> str:
    """One line naming the flag and the field: ``--planner: population: Input should be ...``; the field's path
    as the REST API names it (:func:`app.api.errors.field_path`: no union member tags)."""
    from app.api.errors import field_path

    err = exc.errors()[0]
    head, _, where = field_path(err["loc"]).partition(".")
    if head in SPEC_OPTIONS:
        return f"{SPEC_OPTIONS[head]}: {where + ': ' if where else ''}{err['msg']}"
    return f"{field_path(err['loc']) or 'value'}: {err['msg']}"


def _record_resolver(rec: Any) -> Any:
    """Resolve a model record id to its bundle directory in the CLI's database."""

    def resolve(model_id: int) -> Path:
        from app.db.models import Model

        with rec.db.read() as s:
            m = s.get(Model, model_id)
            if m is None or m.status != "succeeded" or not m.artifact_dir:
                raise ValueError(f"model.id: model {model_id} is not a succeeded model")
            path = Path(m.artifact_dir)
            return (path if path.is_absolute() else rec.data_dir / path).resolve()

    return resolve


def register(cli: typer.Typer) -> None:
    """Add this area's commands to ``cli``."""

    @cli.command("experiment")
    def experiment(
        spec: Path | None = typer.Option(
            None,
            "--spec",
            help="An ExperimentSpec as a JSON file (docs/spec.md); the flags below override it.",
        ),
        plant: str | None = typer.Option(
            None, help='Plant spec JSON, e.g. {"plant": "rig", "instance_seed": 3} (default: the rig).'
        ),
        model: str | None = typer.Option(
            None,
            help="analytical | paper:surrogate | paper:combined | record:ID | a bundle directory | ModelRef JSON "
            "(default: analytical).",
        ),
        reference: str | None = typer.Option(
            None, help='Reference spec JSON, e.g. {"kind": "random_steps", "n": 4, "hold_s": 4.0}.'
        ),
        planner: str | None = typer.Option(
            None,
            "--planner",
            "--controller",
            help='Planner spec JSON, e.g. {"planner": "nempc", "population": 400}.',
        ),
        duration: float | None = typer.Option(None, help="Seconds (default: the reference's duration)."),
        mode: str | None = typer.Option(None, help="simulated | realtime (default: realtime for a robot)."),
        planning: str | None = typer.Option(
            None,
            help="realtime: sync (one planner step per tick) | async (the planner runs on its own thread).",
        ),
        preview: bool | None = typer.Option(None, "--preview/--no-preview", help="Preview the reference."),
        seed: int | None = typer.Option(None, help="Plant seed (the planner's seed is in --planner)."),
        device: str = typer.Option("cpu", help="cpu | cuda."),
        threads: int | None = typer.Option(1, help="torch CPU threads."),
        paper_dir: Path = typer.Option(
            DEFAULT_DLMPC, "--paper-dir", "--dlmpc-dir", help="The paper's networks (for paper:*)."
        ),
        out: Path | None = typer.Option(
            None, help="Write timeseries.csv and result.json here (default: the record's artifact directory)."
        ),
        data_dir: Path | None = typer.Option(
            None, "--data-dir", help="records database and artifacts [env SOFTMPC_DATA_DIR, default ./var]"
        ),
    ) -> None:
        """Run one closed-loop experiment (an ExperimentSpec), record it; print its metrics as one JSON line."""
        import torch

        from app.db.recording import record
        from core.experiments.run import run_experiment
        from core.plants.registry import PlantContext

        the_spec = experiment_spec_from_options(spec, plant, model, reference, planner, duration, mode, preview,
                                                seed, planning)  # fmt: skip
        if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
            fail(f"--device: {device!r} is not cpu or cuda")
        if threads is not None:
            torch.set_num_threads(threads)
        params = the_spec.model_dump(mode="json")
        with record("experiment", params=params, seed=the_spec.seed, data_dir=data_dir, artifact_dir=out,
                    name=the_spec.label()) as rec:  # fmt: skip
            context = PlantContext(resolve_record=_record_resolver(rec), paper_dir=paper_dir)
            with _progress_bar("experiment") as cb:
                try:
                    res = run_experiment(the_spec, progress=cb, device=device, context=context)
                except (FileNotFoundError, ValueError) as exc:
                    fail(str(exc).splitlines()[0])
            res.write_csv(rec.artifact_dir / "timeseries.csv")
            from core.data.mcap import save_plan

            save_plan(res.plan, rec.artifact_dir)  # the whole predicted path per step, for the MCAP export
            (rec.artifact_dir / "result.json").write_text(
                json.dumps({"metrics": res.metrics, "meta": res.meta}, indent=2, default=str)
            )
            rec.set(plant=the_spec.plant.plant)
            if the_spec.model.kind == "record":
                rec.set(model_id=the_spec.model.id)
            rec.set_metrics(res.metrics)
        typer.echo(json.dumps(res.metrics))

    def _reproduce_adapt(preset: str, out: Path, seed: int, device: str, rig: str | None, threads: int | None,
                         surrogate: Path | None, combined: Path | None, drift: str | None,
                         refit: str | None, steps: str | None = None,
                         loop: dict[str, Any] | None = None) -> None:  # fmt: skip
        """``reproduce --adapt`` (core/experiments/adapt.py): validate, run, print the goals' figures."""
        from core.experiments.adapt import adapt as run_adapt
        from core.experiments.adapt import adapt_refit
        from core.experiments.presets import PRESETS
        from core.learning.refit import RefitConfig
        from core.plants.rig.drift import DriftConfig

        if preset not in PRESETS:
            fail(f"--preset: {preset!r} is not one of {', '.join(PRESETS)}")
        rig_over = parse_json("--rig", rig, None)
        if rig_over is not None and not isinstance(rig_over, dict):
            fail("--rig: must be a JSON object")
        if (rig_over or {}).get("plant", "rig") != "rig":
            fail("--rig: the adaptation experiment drifts the virtual rig (plant = rig)")
        typed: dict[str, Any] = {}
        for flag, text, cls in (("--drift", drift, DriftConfig), ("--refit", refit, RefitConfig)):
            body = parse_json(flag, text, None)
            if body is not None:
                if not isinstance(body, dict):
                    fail(f"{flag}: must be a JSON object of {cls.__name__} fields")
                if (cls is RefitConfig and (loop or {}).get("mode") == "realtime"
                        and body.get("latency_s") is not None):  # fmt: skip
                    fail(
                        "--refit: latency_s must be null with --mode realtime (answers are taken on arrival)"
                    )
                try:  # --refit: the fields given go over the documented DEFAULT_REFIT
                    typed[flag[2:]] = adapt_refit(body) if cls is RefitConfig else cls.model_validate(body)
                except ValidationError as exc:
                    fail(f"{flag}: {_first_error(exc)}")
        step_fields = parse_json("--steps", steps, None)
        if step_fields is not None:
            from core.experiments.references import RandomStepsSpec

            if not isinstance(step_fields, dict) or "seed" in step_fields:
                fail("--steps: must be a JSON object of RandomStepsSpec fields without seed (--seed is used)")
            try:
                RandomStepsSpec.model_validate({**step_fields, "seed": seed})
            except ValidationError as exc:
                fail(f"--steps: {_first_error(exc)}")
            typed["steps"] = step_fields
        with _progress_bar(f"reproduce --adapt {preset}") as cb:
            try:
                r = run_adapt(preset, out, seed, device, rig_over, cb, surrogate_bundle=surrogate,
                              combined_bundle=combined, threads=threads, **typed, **(loop or {}))  # fmt: skip
            except ValidationError as exc:
                fail(f"--rig: {_first_error(exc)}")
            except ValueError as exc:
                fail(str(exc))
        keys = ("after_drift", "adaptive_vs_offline", "adaptive_vs_frozen_reduction", "swaps", "accepted",
                "candidates")  # fmt: skip
        typer.echo(json.dumps({"out": str(out), **{k: r[k] for k in keys}}, indent=2, default=str))
        stopped = [n for n, m in r["experiments"].items() if m.get("safety_stop")]
        if stopped:  # a real-time run that stopped early is not a result: say so, and exit non-zero
            typer.echo(f"error: {len(stopped)} real-time run(s) stopped early ({', '.join(stopped)}): "
                       f"{r['experiments'][stopped[0]]['safety_stop'].get('reason', '')} (see {out / 'adapt.md'})",
                       err=True)  # fmt: skip
            raise typer.Exit(1)

    @cli.command("reproduce")
    def reproduce_cmd(
        preset: str = typer.Option("smoke", help="smoke (≤ 60 s, meaningless numbers) | quick | paper."),
        out: Path = typer.Option(Path("out/reproduce"), help="Output directory."),
        seed: int = typer.Option(0, help="Seed of every draw."),
        device: str = typer.Option("cpu", help="cpu | cuda."),
        rig: str | None = typer.Option(
            None,
            help='The plant standing for the rig: RigConfig overrides JSON, e.g. {"instance_seed": 7}, or a plant '
            'spec, e.g. {"plant": "learned", "model": {"kind": "paper"}} (docs/spec.md).',
        ),
        threads: int | None = typer.Option(1, help="torch CPU threads (1 is fastest on a shared machine)."),
        figures: bool = typer.Option(True, help="Write figures/*.png."),
        hybrid: bool | None = typer.Option(
            None,
            "--hybrid/--no-hybrid",
            help="Train and run analytical + N_err (default: the preset's choice).",
        ),
        error_history: int | None = typer.Option(
            None,
            "--error-history",
            help="k > 1: also train N_err on the last k states and run it (rig_history); 1: off "
            "(default: the preset's choice).",
        ),
        surrogate: Path | None = typer.Option(None, help="Reuse this N_sim bundle instead of training one."),
        only: str | None = typer.Option(None, help="Comma-separated experiment names to run (default: all)."),
        data_dir: Path | None = typer.Option(
            None, "--data-dir", help="records database and artifacts [env SOFTMPC_DATA_DIR, default ./var]"
        ),
        seeds: str | None = typer.Option(
            None, help="Fan out: comma-separated seeds, e.g. 0,1 (one reproduce each; see --instances)."
        ),
        instances: str | None = typer.Option(
            None, help="Fan out: comma-separated rig instance seeds, e.g. 0,3 ('default': the default robot)."
        ),
        executor: str | None = typer.Option(
            None,
            help="Fan-out engine: local (one after another) | ray (default: env SOFTMPC_EXECUTOR, else local).",
        ),
        planners: str = typer.Option(
            "nempc", help="Comma-separated planners for Table 2 at one rollout budget: nempc,mppi,cem,ps."
        ),
        mode: str = typer.Option(
            "simulated", help="simulated | realtime (plants stepping on the wall clock)."
        ),
        planning: str = typer.Option("sync", help="realtime: sync | async (docs/realtime.md)."),
        max_plan_age_s: float | None = typer.Option(
            None, help="realtime, async: stop safely when the newest plan is older (s; default: the horizon)."
        ),
        delay_compensation: bool = typer.Option(
            False,
            help="realtime, async: plan from the state predicted at the plan's first tick (docs/realtime.md).",
        ),
        precision: str | None = typer.Option(
            None,
            help="The planner's model precision: float32 | bfloat16 | auto (default: the preset's, float32).",
        ),
        adapt: bool = typer.Option(
            False,
            "--adapt",
            help="Instead: the combined model frozen / refit online / retrained offline on a "
            "drifting rig (adapt.json, adapt.md; docs/learning.md); with --mode realtime the three runs one after "
            "another on the wall clock.",
        ),
        drift: str | None = typer.Option(
            None, help="--adapt: the drift, DriftConfig JSON (default: the documented)."
        ),
        refit: str | None = typer.Option(
            None,
            help="--adapt: the online refit, RefitConfig fields (JSON) over the documented DEFAULT_REFIT, e.g. "
            '{"swap_settled_s": 1.0}.',
        ),
        steps: str | None = typer.Option(
            None,
            help='--adapt: the step reference, RandomStepsSpec fields JSON (default {"n": 60, "hold_s": 2.0, '
            '"bound": 0.8}).',
        ),
        combined: Path | None = typer.Option(
            None,
            help="Reuse this N_sim + N_err bundle (needs --surrogate, its N_sim; --adapt: the pre-drift one).",
        ),
    ) -> None:
        """Data → N_sim → N_err → closed-loop experiments → results.json, table2.md, figures (Table 2).

        The run is recorded as a pipeline in the database (its summary metrics; the files stay in --out).
        With --seeds and/or --instances: one reproduce per (seed, instance) into OUT/seed-S_instance-I/, and
        OUT/aggregate.json + aggregate.md with n, mean, std and 95 % CI per experiment and statistic."""
        from core.experiments.reproduce import EXPERIMENT_PRESETS, reproduce
        from core.plants.registry import PlantContext

        if error_history is not None and not 1 <= error_history <= 10:
            fail("--error-history: must be in 1..10")
        if mode not in ("simulated", "realtime"):
            fail(f"--mode: {mode!r} is not simulated or realtime")
        if planning not in ("sync", "async") or (planning == "async" and mode != "realtime"):
            fail(f"--planning: {planning!r} must be sync, or async with --mode realtime")
        if max_plan_age_s is not None and (planning != "async" or not 0 < max_plan_age_s <= 10):
            fail("--max-plan-age-s: a bound in (0, 10] s, with --mode realtime --planning async")
        if delay_compensation and planning != "async":
            fail("--delay-compensation: only with --mode realtime --planning async")
        if adapt:
            ignored = {"--hybrid/--no-hybrid": hybrid is not None, "--error-history": error_history is not None,
                       "--only": only is not None, "--seeds": seeds is not None, "--instances": instances is not None,
                       "--executor": executor is not None, "--planners": planners.strip() != "nempc",
                       "--precision": precision is not None, "--data-dir": data_dir is not None}  # fmt: skip
            for flag, given in ignored.items():
                if given:
                    fail(f"{flag}: not an option of --adapt (its three runs are the preset's NEMPC with the "
                         f"combined model, written to --out only)")  # fmt: skip
            _reproduce_adapt(
                preset, out, seed, device, rig, threads, surrogate, combined, drift, refit, steps,
                {"mode": mode, "planning": planning, "max_plan_age_s": max_plan_age_s,
                 "delay_compensation": delay_compensation},
            )  # fmt: skip
            return
        if seeds is not None or instances is not None:
            _reproduce_fanout(preset, out, seed, device, rig, threads, figures, hybrid, only, data_dir, seeds,
                              instances, executor, error_history)  # fmt: skip
            return

        if preset not in EXPERIMENT_PRESETS:
            fail(f"--preset: {preset!r} is not one of {', '.join(EXPERIMENT_PRESETS)}")
        if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
            fail(f"--device: {device!r} is not cpu or cuda")
        from core.control.planners import planner_config_classes

        planner_list = tuple(dict.fromkeys(p.strip() for p in planners.split(",") if p.strip())) or ("nempc",)
        unknown = [p for p in planner_list if p not in planner_config_classes()]
        if unknown:
            fail(f"--planners: {unknown[0]!r} is not one of {', '.join(planner_config_classes())}")
        rig_over = parse_json("--rig", rig, None)
        if rig_over is not None and not isinstance(rig_over, dict):
            fail("--rig: must be a JSON object")
        from core.control.config import Precision

        if precision is not None and precision not in get_args(Precision):
            fail(f"--precision: {precision!r} is not {', '.join(get_args(Precision))}")
        if combined is not None and surrogate is None:
            fail("--combined: needs --surrogate (the N_sim bundle the N_err was trained on)")
        from app.db.recording import record
        from app.jobs.kinds.pipeline import pipeline_metrics

        params = {"preset": preset, "seed": seed, "device": device, "rig": rig_over, "hybrid": hybrid,
                  "error_history": error_history, "surrogate": str(surrogate) if surrogate else None,
                  "combined": str(combined) if combined else None, "only": only, "planners": list(planner_list), "mode": mode, "planning": planning,
                  "max_plan_age_s": max_plan_age_s, "delay_compensation": delay_compensation,
                  "precision": precision}  # fmt: skip
        with record("pipeline", params=params, seed=seed, data_dir=data_dir, artifact_dir=out,
                    name=f"reproduce-{preset}-seed{seed}") as rec:  # fmt: skip
            with _progress_bar(f"reproduce {preset}") as cb:
                try:
                    result = reproduce(
                        preset,  # type: ignore[arg-type]
                        out,
                        seed,
                        device,
                        rig_over,
                        cb,
                        threads=threads,
                        figures=figures,
                        hybrid=hybrid,
                        error_history=error_history,
                        surrogate_bundle=surrogate,
                        combined_bundle=combined,
                        experiments=tuple(only.split(",")) if only else None,
                        context=PlantContext(paper_dir=DEFAULT_DLMPC),
                        planners=planner_list,
                        mode=mode,
                        planning=planning,
                        max_plan_age_s=max_plan_age_s,
                        delay_compensation=delay_compensation,
                        precision=precision,
                    )
                except ValidationError as exc:
                    fail(f"--rig: {_first_error(exc)}")
                except RuntimeError as exc:  # e.g. a real-time run whose planner never published a fresh plan
                    typer.echo(f"error: {str(exc).splitlines()[0]}", err=True)
                    raise typer.Exit(1) from None
            rec.set(preset=preset)
            rec.set_metrics(pipeline_metrics(result))
        ex = result["experiments"]
        typer.echo(
            json.dumps(
                {
                    "out": str(out),
                    "improvement": result["improvement"],
                    **{
                        name: {k: ex[name][k] for k in ("mean_error", "median_error", "itae")}
                        for name in ("sim_surrogate", "rig_surrogate", "rig_combined")
                        if name in ex
                    },
                    "meaningless": result["meaningless"],
                }
            )
        )
        stopped = [n for n, m in ex.items() if m.get("safety_stop")]
        if stopped:  # a real-time run that stopped early is not a result: say so, and exit non-zero
            typer.echo(f"error: {len(stopped)} real-time experiment(s) stopped early ({', '.join(stopped)}): "
                       f"{ex[stopped[0]]['safety_stop'].get('reason', '')} (see {out / 'table2.md'})", err=True)  # fmt: skip
            raise typer.Exit(1)

    def _reproduce_fanout(
        preset: str,
        out: Path,
        seed: int,
        device: str,
        rig: str | None,
        threads: int | None,
        figures: bool,
        hybrid: bool | None,
        only: str | None,
        data_dir: Path | None,
        seeds: str | None,
        instances: str | None,
        executor: str | None,
        error_history: int | None = None,
    ) -> None:
        """``reproduce --seeds/--instances``: core.experiments.fanout over the combinations, locally or on Ray."""
        import os

        from core.experiments.fanout import fanout_reproduce
        from core.experiments.reproduce import EXPERIMENT_PRESETS

        if preset not in EXPERIMENT_PRESETS:
            fail(f"--preset: {preset!r} is not one of {', '.join(EXPERIMENT_PRESETS)}")
        if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
            fail(f"--device: {device!r} is not cpu or cuda")
        seed_list: list[int] = (
            [seed]
            if seeds is None
            else [v for v in _int_list("--seeds", seeds, allow_default=False) if v is not None]
        )
        inst_list = [None] if instances is None else _int_list("--instances", instances, allow_default=True)
        if len(set(seed_list)) != len(seed_list):
            fail("--seeds: must not repeat a value")
        if len(set(inst_list)) != len(inst_list):
            fail("--instances: must not repeat a value")
        engine = executor or os.environ.get("SOFTMPC_EXECUTOR", "local")
        if engine not in ("local", "ray"):
            fail(f"--executor: {engine!r} is not local or ray")
        rig_over = parse_json("--rig", rig, None)
        if rig_over is not None and not isinstance(rig_over, dict):
            fail("--rig: must be a JSON object")
        if rig_over and rig_over.get("plant", "rig") != "rig" and inst_list != [None]:
            fail("--instances: rig instances need the rig, not plant " + repr(rig_over["plant"]))
        options: dict[str, Any] = {"device": device, "rig": rig_over, "threads": threads, "figures": figures,
                                   "hybrid": hybrid, "error_history": error_history,
                                   "experiments": tuple(only.split(",")) if only else None}  # fmt: skip
        from app.db.recording import record

        params = {"preset": preset, "seeds": seed_list, "instances": inst_list, "executor": engine,
                  **{k: v for k, v in options.items() if k != "experiments"}, "only": only}  # fmt: skip
        name = f"reproduce-{preset}-fanout-{len(seed_list) * len(inst_list)}"
        with record("pipeline", params=params, seed=seed_list[0], data_dir=data_dir, artifact_dir=out,
                    name=name) as rec:  # fmt: skip
            with _progress_bar(f"reproduce {preset} × {len(seed_list) * len(inst_list)}") as cb:

                def on_done(done: int, total: int) -> None:
                    cb(ProgressEvent(done / total, f"{done}/{total} combination(s) done"))

                from app.jobs.ray_executor import fanout_engine

                address = os.environ.get("SOFTMPC_RAY_ADDRESS") or None
                map_items, label = fanout_engine(engine, address, "experiment_batch", on_done)

                try:
                    result = fanout_reproduce(preset, out, seed_list, inst_list, map_items=map_items,
                                              engine=label, progress=cb, **options)  # fmt: skip
                except ValidationError as exc:
                    fail(f"--rig: {_first_error(exc)}")
                except RuntimeError as exc:  # e.g. a real-time run whose planner never published a fresh plan
                    typer.echo(f"error: {str(exc).splitlines()[0]}", err=True)
                    raise typer.Exit(1) from None
            rec.set(preset=preset)
            rec.set_metrics(
                {"combinations": result["n"], "wall_s": result["wall_s"],
                 **{f"improvement_{k}_mean": v["mean"] for k, v in result["improvement"].items()}}
            )  # fmt: skip
        from app.db.base import json_safe

        summary = {"out": str(out), "n": result["n"], "engine": label, "improvement": result["improvement"],
                   "experiments": result["experiments"], "meaningless": result["meaningless"]}  # fmt: skip
        typer.echo(json.dumps(json_safe(summary)))  # no interval (n < 3) is null, as in aggregate.json

    @bench.command("nempc")
    def bench_nempc_cmd(
        population: int = typer.Option(1500, help="Population size."),
        horizon: int = typer.Option(5, help="Horizon (model steps of 0.02 s)."),
        model: str = typer.Option("combined", help="surrogate | combined | analytical (paper-size)."),
        device: str = typer.Option("cpu", help="cpu | cuda."),
        dtype: str = typer.Option(
            "auto", help="auto (float32, and bfloat16 only where native) | float32 | bfloat16 (forced)."
        ),
        threads: int | None = typer.Option(None, help="torch CPU threads (default: torch's)."),
        repeats: int = typer.Option(20, help="Timed generations."),
        dlmpc_dir: Path = typer.Option(DEFAULT_DLMPC, help="The paper's networks."),
        fuse: bool = typer.Option(True, help="Fused inference path (and the unfused one as baseline)."),
        ablation: bool = typer.Option(
            False, help="Also time the fused path as it was before the packed one (portable, 768-row blocks)."
        ),
        bundle: Path | None = typer.Option(
            None, help="A trained model's folder (e.g. a reproduce's models/combined) instead of --model."
        ),
        as_json: bool = typer.Option(False, "--json", help="Print one JSON line."),
    ) -> None:
        """Time one NEMPC generation; compare with the GEMM at the model's shape, same dtype, in the same run."""
        from core.experiments.bench import bench_nempc_suite

        if model not in ("surrogate", "combined", "analytical"):
            fail(f"--model: {model!r} is not surrogate, combined or analytical")
        if dtype not in ("auto", "float32", "bfloat16"):
            fail(f"--dtype: {dtype!r} is not auto, float32 or bfloat16")
        if not 8 <= population <= 200_000:
            fail("--population: must be in 8..200000")
        if not 1 <= horizon <= 200:
            fail("--horizon: must be in 1..200")
        if repeats < 1:
            fail("--repeats: must be ≥ 1")
        if bundle is not None and not (bundle / "metadata.json").is_file():
            fail(f"--bundle: {bundle} is not a model folder (no metadata.json)")
        r = bench_nempc_suite(
            population=population,
            horizon=horizon,
            model=model,
            device=device,
            dtype=dtype,  # type: ignore[arg-type]
            threads=threads,
            repeats=repeats,
            dlmpc_dir=dlmpc_dir,
            fuse=fuse,
            ablation=ablation,
            bundle=bundle,
        )
        if as_json:
            typer.echo(json.dumps(r))
            return

        def show(run: dict[str, Any]) -> None:
            for k, v in run.items():
                if k in ("runs", "bfloat16_skipped"):
                    continue
                if isinstance(v, dict):
                    v = ", ".join(
                        f"{a}={b:.4g}" if isinstance(b, float) else f"{a}={b}" for a, b in v.items()
                    )
                elif isinstance(v, list):
                    sep = " – " if k.endswith("_range") else " × "
                    parts = [" × ".join(map(str, b)) if isinstance(b, list) else b for b in v]  # shapes
                    v = (", " if any(isinstance(b, list) for b in v) else sep).join(
                        f"{b:.4g}" if isinstance(b, float) else str(b) for b in parts
                    )
                typer.echo(f"{k:28s} {v:.4g}" if isinstance(v, float) else f"{k:28s} {v}")

        runs = list(r["runs"].items())
        show(runs[0][1])
        for name, run in runs[1:]:
            typer.echo(f"--- {name}")
            show({k: v for k, v in run.items() if k not in r or r[k] != v or k in ("dtype", "precision")})
        if r["bfloat16_skipped"]:
            typer.echo(r["bfloat16_skipped"])
