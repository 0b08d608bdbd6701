"""``softmpc bench planner``: one control step of each planner at the same rollout budget, pytorch_mppi beside ours.

Every planner is sized by :func:`core.control.planners.with_budget` to the same number of sequences rolled out
per step (``--rollouts``; × horizon one-step model evaluations), warmed up, then timed step by step, interleaved
(every planner sees the same machine load). pytorch_mppi's MPPI (when installed) runs on the same model, cost,
bounds and budget (:class:`core.control.mppi.ReferenceMPPI`, free sequences: knots = horizon) and is timed in
the same loop beside our MPPI at knots = horizon (``mppi_free``), so the two times compare like for like.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path
from typing import Any

import typer

from app.cli.common import bench, fail

DEFAULT_DLMPC = Path(__file__).resolve().parents[3] / "shared" / "data" / "dlmpc"
KNOWN = ("nempc", "mppi", "cem", "ps")


def bench_planners(
    planners: list[str],
    rollouts: int = 1500,
    horizon: int = 5,
    knots: int = 1,
    model: str = "combined",
    *,
    device: str = "cpu",
    threads: int | None = None,
    repeats: int = 20,
    dlmpc_dir: Path | None = None,
    reference: bool = True,
) -> dict[str, Any]:
    """Median step time (ms) of each planner at ``rollouts`` sequences per step; one JSON-able dict.

    Per planner: its rollouts per step (CEM's nearest budget not above), median and 90th-percentile step time,
    rollouts per second and model GFLOP per step. ``reference`` adds pytorch_mppi and our MPPI at knots =
    horizon (``mppi_free``), and their ratio ``pytorch_mppi_over_ours`` (> 1: ours is faster).
    """
    import numpy as np
    import torch

    from core.control.planners import make_planner, rollout_budget, with_budget
    from core.experiments.bench import bench_model
    from core.state import default_x0
    from core.version import code_revision

    if threads is not None:
        torch.set_num_threads(threads)
    dev = torch.device(device)
    net = bench_model(model, dev, dlmpc_dir)  # type: ignore[arg-type]
    base = {"horizon": horizon, "knots": min(knots, horizon)}
    ctrls: dict[str, Any] = {}
    budgets: dict[str, int] = {}
    for kind in planners:
        spec = with_budget({"planner": kind, **base}, rollouts)
        ctrls[kind] = make_planner(spec, net, dev)
        budgets[kind] = rollout_budget(spec)
    ref_error = None
    if reference:
        try:
            from core.control.mppi import MPPIConfig, ReferenceMPPI

            free = MPPIConfig(samples=rollouts, horizon=horizon, knots=horizon)
            ctrls["pytorch_mppi"] = ReferenceMPPI(net, free, dev)
            ctrls["mppi_free"] = make_planner(free, net, dev)
            budgets["pytorch_mppi"] = budgets["mppi_free"] = rollouts
        except ImportError as exc:  # the dev extra is not installed
            ref_error = f"pytorch_mppi not installed ({exc})"
    x0 = default_x0()
    x0[:4] = 200.0
    goal = np.zeros(8)
    goal[6:] = (0.4, -0.3)

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)

    for c in ctrls.values():
        c.reset(x0)
        for _ in range(3):
            c.step(x0, goal)
    rng = np.random.default_rng(0)
    times: dict[str, list[float]] = {k: [] for k in ctrls}
    for _ in range(repeats):
        x = x0.copy()
        x[6:] += rng.normal(0, 0.05, 2)
        for k, c in ctrls.items():  # interleaved: all see the same machine load
            sync()
            t0 = time.perf_counter()
            c.step(x, goal)
            sync()
            times[k].append(time.perf_counter() - t0)
    out: dict[str, Any] = {}
    for k, c in ctrls.items():
        med = statistics.median(times[k])
        frame = getattr(c, "frame", c)
        flop = frame.generation_flops() if k != "pytorch_mppi" else None
        out[k] = {
            "rollouts_per_step": budgets[k],
            "step_ms": med * 1e3,
            "step_ms_p90": float(np.percentile(times[k], 90)) * 1e3,
            "rollouts_per_s": budgets[k] / med,
            "model_gflop_per_step": None if flop is None else flop / 1e9,
        }
    ratio = None
    if "pytorch_mppi" in out:
        ratio = out["pytorch_mppi"]["step_ms"] / out["mppi_free"]["step_ms"]
    return {
        "rollouts": rollouts,
        "horizon": horizon,
        "knots": base["knots"],
        "model": model,
        "device": str(dev),
        "threads": torch.get_num_threads(),
        "repeats": repeats,
        "planners": out,
        "pytorch_mppi_over_ours": ratio,
        "reference_error": ref_error,
        "code_revision": code_revision(),
    }


def register(cli: typer.Typer) -> None:
    """Add ``bench planner`` (the ``bench`` group is shared; ``cli`` is unused)."""

    @bench.command("planner")
    def bench_planner_cmd(
        planner: str = typer.Option("nempc,mppi,cem,ps", help="Comma-separated: nempc, mppi, cem, ps."),
        rollouts: int = typer.Option(1500, help="Sequences rolled out per step, the same for every planner."),
        horizon: int = typer.Option(5, help="Horizon (model steps of 0.02 s)."),
        knots: int = typer.Option(1, help="Knots per sequence (1 = constant over the horizon)."),
        model: str = typer.Option("combined", help="surrogate | combined | analytical (paper-size)."),
        device: str = typer.Option("cpu", help="cpu | cuda."),
        threads: int | None = typer.Option(None, help="torch CPU threads (default: torch's)."),
        repeats: int = typer.Option(20, help="Timed steps per planner."),
        dlmpc_dir: Path = typer.Option(DEFAULT_DLMPC, help="The paper's networks."),
        reference: bool = typer.Option(True, help="Also time pytorch_mppi (dev extra) beside our MPPI."),
        as_json: bool = typer.Option(False, "--json", help="Print one JSON line."),
    ) -> None:
        """Time one step of each planner at the same rollout budget (and pytorch_mppi beside our MPPI)."""
        kinds = [p.strip() for p in planner.split(",") if p.strip()]
        if not kinds:
            fail("--planner: give at least one of nempc, mppi, cem, ps")
        for k in kinds:
            if k not in KNOWN:
                fail(f"--planner: {k!r} is not one of {', '.join(KNOWN)}")
        if len(set(kinds)) != len(kinds):
            fail("--planner: must not repeat a planner")
        if model not in ("surrogate", "combined", "analytical"):
            fail(f"--model: {model!r} is not surrogate, combined or analytical")
        if not 8 <= rollouts <= 200_000:
            fail("--rollouts: must be in 8..200000")
        if not 1 <= horizon <= 200:
            fail("--horizon: must be in 1..200")
        if not 1 <= knots <= horizon:
            fail("--knots: must be in 1..horizon")
        if repeats < 1:
            fail("--repeats: must be ≥ 1")
        if threads is not None and threads < 1:
            fail("--threads: must be ≥ 1")
        if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
            fail(f"--device: {device!r} is not cpu or cuda")
        try:
            r = bench_planners(kinds, rollouts, horizon, knots, model, device=device, threads=threads,
                               repeats=repeats, dlmpc_dir=dlmpc_dir, reference=reference)  # fmt: skip
        except ValueError as exc:
            fail(str(exc).splitlines()[0])
        if as_json:
            typer.echo(json.dumps(r))
            return
        typer.echo(f"rollouts {r['rollouts']}  horizon {r['horizon']}  knots {r['knots']}  model {r['model']}  "
                   f"device {r['device']}  threads {r['threads']}")  # fmt: skip
        typer.echo(f"{'planner':14s} {'rollouts':>9s} {'step ms':>9s} {'p90 ms':>9s} {'rollouts/s':>11s}")
        for k, v in r["planners"].items():
            typer.echo(f"{k:14s} {v['rollouts_per_step']:9d} {v['step_ms']:9.3f} {v['step_ms_p90']:9.3f} "
                       f"{v['rollouts_per_s']:11.4g}")  # fmt: skip
        if r["pytorch_mppi_over_ours"] is not None:
            typer.echo(f"pytorch_mppi / ours (MPPI, knots = horizon): {r['pytorch_mppi_over_ours']:.3g}")
        elif r["reference_error"]:
            typer.echo(r["reference_error"])

    @bench.command("loop")
    def bench_loop_cmd(
        planner: str = typer.Option("nempc", help="nempc | mppi | cem | ps."),
        rollouts: int = typer.Option(1500, help="Sequences rolled out per step."),
        horizon: int = typer.Option(5, help="Horizon (model steps of 0.02 s)."),
        rate_hz: float = typer.Option(100.0, "--rate-hz", help="Actuation rate (Hz): 100 = the paper's."),
        model: str = typer.Option("combined", help="surrogate | combined (the paper's networks)."),
        plant: str = typer.Option("rig", help="rig | analytical: the plant stepping in wall-clock time."),
        seconds: float = typer.Option(10.0, help="Wall seconds to run the loop (≤ 600)."),
        threads: int | None = typer.Option(None, help="torch CPU threads (default: torch's)."),
        device: str = typer.Option("cpu", help="cpu | cuda."),
        dlmpc_dir: Path = typer.Option(DEFAULT_DLMPC, help="The paper's networks."),
        max_plan_age_s: float | None = typer.Option(
            None, help="Stale-plan bound (s; default: the horizon, at least five periods)."
        ),
        as_json: bool = typer.Option(False, "--json", help="Print one JSON line."),
    ) -> None:
        """The asynchronous loop's actuation timing: jitter, deadline misses, plan age and latency (wall clock,
        at the plant's boundary) with the planner thread running the given planner over the paper's networks
        against the virtual rig (or the analytical plant) in wall-clock time."""
        import torch

        from core.control.planners import with_budget
        from core.experiments.bench import bench_model
        from core.experiments.bench_loop import bench_async_loop

        if planner not in KNOWN:
            fail(f"--planner: {planner!r} is not one of {', '.join(KNOWN)}")
        if model not in ("surrogate", "combined"):
            fail(f"--model: {model!r} is not surrogate or combined")
        if plant not in ("rig", "analytical"):
            fail(f"--plant: {plant!r} is not rig or analytical")
        if not 0 < seconds <= 600:
            fail("--seconds: must be in (0, 600]")
        if not 1 <= rate_hz <= 1000:
            fail("--rate-hz: must be in 1..1000")
        if not 1 <= horizon <= 200:
            fail("--horizon: must be in 1..200")
        if max_plan_age_s is not None and not 0 < max_plan_age_s <= 60:
            fail("--max-plan-age-s: must be in (0, 60]")
        if threads is not None:
            if threads < 1:
                fail("--threads: must be ≥ 1")
            torch.set_num_threads(threads)
        try:
            net = bench_model(model, torch.device(device), dlmpc_dir)  # type: ignore[arg-type]
            spec = with_budget(
                {"planner": planner, "horizon": horizon, "control_dt": 1.0 / rate_hz}, rollouts
            )
            r = bench_async_loop(
                net, spec, seconds=seconds, plant=plant, device=device, max_plan_age_s=max_plan_age_s
            )
        except (ValueError, FileNotFoundError) as exc:
            fail(str(exc).splitlines()[0])
        except RuntimeError as exc:  # e.g. no first plan fresh enough within the warm-up
            typer.echo(f"error: {str(exc).splitlines()[0]}", err=True)
            raise typer.Exit(1) from None
        if as_json:
            typer.echo(json.dumps(r))
            return
        typer.echo(f"{r['planner']}  rollouts {rollouts}  horizon {horizon}  {rate_hz:g} Hz  model {model}  "
                   f"plant {r['plant']} (clock slip {r['plant_slip_s'] or 0.0:.3f} s)  "
                   f"threads {r['threads']}  cpu {r['cpu']} ({r['cpus']})  torch {r['torch']}")  # fmt: skip
        stop = r["safety_stop"]
        typer.echo(f"ticks {r['control_ticks']:.0f}  sent {r['rows']}  skipped {r['ticks_skipped']:.0f}  "
                   f"deadline misses {r['deadline_misses']:.0f}"
                   + (f"  SAFETY STOP: {stop.get('reason')}" if stop else ""))  # fmt: skip
        for key, label in (
            ("jitter", "jitter (tick → send)"),
            ("plan_age", "plan age"),
            ("latency", "latency"),
        ):
            med, p99, mx = (r.get(f"{key}_{s}_ms") for s in ("median", "p99", "max"))
            if med is not None:
                typer.echo(f"{label:22s} median {med:8.3f} ms  p99 {p99:8.3f} ms  max {mx:8.3f} ms")
        if r["plan_age_p99_periods"] is not None:
            typer.echo(f"plan age p99 = {r['plan_age_p99_periods']:.2f} control periods (bar: ≤ 3)")
        typer.echo(f"planner: {r['generations_per_s']:.1f} generations/s, median {r['generation_median_ms']:.2f} ms"
                   f"  mean error {r['mean_error']:.4f} rad")  # fmt: skip
