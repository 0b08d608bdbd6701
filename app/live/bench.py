"""``softmpc bench live``: the control loop's step time with live streaming on versus off.

The same closed loop (NEMPC on the analytical model against the analytical plant, a step reference, seeded) runs
alternately without ``on_frame`` and with a :class:`~app.live.publisher.FramePublisher` streaming to a real live
view (viser server + frame receiver + render thread) in a separate process, as in the service. Runs alternate
off/on/on/off... so drift on a shared machine cancels; the figures are ratios of medians within one invocation.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import typer

from app.cli.common import bench, fail


def _serve_view(conn: Any) -> None:
    """Child process: a live view on free ports; sends back the receiver address, then waits for 'stop'."""
    from app.live.view import LiveView

    view = LiveView(port=0).start()
    conn.send(view.receiver_address)
    conn.recv()
    conn.send({"frames_drawn": view.frames_drawn})
    view.stop()


def _one_run(population: int, horizon: int, duration_s: float, on_frame: Any) -> dict[str, float]:
    from core.control.config import NEMPCConfig
    from core.control.nempc import NEMPC
    from core.experiments.references import StepReference
    from core.experiments.runner import run_closed_loop
    from core.physics.model import AnalyticalStepModel
    from core.physics.params import JointParams
    from core.plants.analytical import AnalyticalPlant

    params = JointParams()
    controller = NEMPC(
        AnalyticalStepModel(params), NEMPCConfig(population=population, horizon=horizon, seed=0)
    )
    reference = StepReference([[0.5, -0.3], [-0.4, 0.4]], hold_s=duration_s / 2)
    t0, c0, p0 = time.perf_counter(), time.thread_time(), time.process_time()
    result = run_closed_loop(
        AnalyticalPlant(params),
        controller,
        reference,
        duration_s=duration_s,
        control_dt=0.01,
        on_frame=on_frame,
    )
    wall = time.perf_counter() - t0
    loop_cpu, proc_cpu = time.thread_time() - c0, time.process_time() - p0
    n = len(result.t)
    return {
        "steps": float(n),
        "step_ms_median": float(np.median(result.step_time_s) * 1e3),
        "step_ms_mean": float(np.mean(result.step_time_s) * 1e3),
        "wall_ms_per_step": wall / n * 1e3,
        # CPU time is what streaming actually costs; unlike wall time it hardly moves with other processes' load.
        "loop_cpu_ms_per_step": loop_cpu / n * 1e3,
        "process_cpu_ms_per_step": proc_cpu / n * 1e3,
    }


def micro(address: str, n: int = 20000) -> dict[str, float]:
    """Per-frame costs: the loop-side call (µs) and the sender's encode + send of one datagram (µs)."""
    from app.live.publisher import FramePublisher, encode_message

    frame = {
        "t": 1.0,
        "x_meas": [200.0, 8.0, 8.0, 100.0, 0.1, -0.1, 0.4, -0.2],
        "x_true": [200.0, 8.0, 8.0, 100.0, 0.1, -0.1, 0.4, -0.2],
        "ref": [0.5, -0.3],
        "u": [210.0, 8.0, 8.0, 90.0],
        "plan": [[0.4 + 0.01 * i, -0.2] for i in range(6)],
        "metrics": {"mean_error": 0.1, "step_time_ms": 5.0, "step": 100},
    }
    pub = FramePublisher(address, "bench-micro", max_rate_hz=60)
    t0 = time.perf_counter()
    for _ in range(n):
        pub(frame)
    call_us = (time.perf_counter() - t0) / n * 1e6
    pub.close()
    msg = {"v": 1, "kind": "frame", "experiment_id": "x", "frame": frame}
    data = b""
    t0 = time.perf_counter()
    for _ in range(2000):
        data = encode_message(msg)
    encode_us = (time.perf_counter() - t0) / 2000 * 1e6
    return {"call_us": call_us, "encode_us": encode_us, "datagram_bytes": float(len(data))}


def measure(
    population: int = 256, horizon: int = 5, duration_s: float = 1.0, repeats: int = 3, threads: int = 1
) -> dict[str, Any]:
    """Alternate ``repeats`` pairs of runs (off/on, then on/off, ...) and summarise them (ratios on / off).

    torch runs single-threaded here (``threads``) so the figures vary less on a shared machine."""
    import torch

    from app.live.publisher import FramePublisher

    torch.set_num_threads(threads)

    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_serve_view, args=(child,), daemon=True)
    proc.start()
    try:
        if not parent.poll(120):
            raise RuntimeError("the live view process did not start")
        address = parent.recv()
        _one_run(population, horizon, min(duration_s, 0.2), None)  # warm-up (torch, caches), not counted
        runs: dict[str, list[dict[str, float]]] = {"off": [], "on": []}
        sent = 0
        for i in range(repeats):
            for mode in ("off", "on") if i % 2 == 0 else ("on", "off"):
                if mode == "on":
                    pub = FramePublisher(address, f"bench-{i}", label="bench")
                    run = _one_run(population, horizon, duration_s, pub)
                    pub.close()
                    wall_s = run["wall_ms_per_step"] * run["steps"] / 1e3
                    run["sender_cpu_fraction"] = pub.sender_cpu_s / wall_s
                    runs["on"].append(run)
                    sent += pub.sent
                else:
                    runs["off"].append(_one_run(population, horizon, duration_s, None))
        costs = micro(address)
        parent.send("stop")
        drawn = parent.recv()["frames_drawn"] if parent.poll(10) else None
    finally:
        proc.join(timeout=10)
        if proc.is_alive():
            proc.terminate()

    def med(mode: str, key: str) -> float:
        return statistics.median(r[key] for r in runs[mode])

    summary = {
        key: {"off": med("off", key), "on": med("on", key), "ratio": med("on", key) / med("off", key)}
        for key in (
            "step_ms_median",
            "step_ms_mean",
            "wall_ms_per_step",
            "loop_cpu_ms_per_step",
            "process_cpu_ms_per_step",
        )
    }
    return {
        "config": {
            "population": population,
            "horizon": horizon,
            "duration_s": duration_s,
            "repeats": repeats,
        },
        "summary": summary,
        "runs": runs,
        "sender_cpu_fraction": statistics.median(r["sender_cpu_fraction"] for r in runs["on"]),
        # CPU of the streaming threads (runner mailbox + publisher sender) relative to the loop thread's own.
        "streaming_threads_cpu_share": statistics.median(
            (r["process_cpu_ms_per_step"] - r["loop_cpu_ms_per_step"]) / r["loop_cpu_ms_per_step"]
            for r in runs["on"]
        ),
        "datagrams_sent": sent,
        "per_frame": costs,
        "frames_drawn_by_view": drawn,
        "within_5_percent": summary["step_ms_median"]["ratio"] <= 1.05,
    }


def bench_live(
    population: int = typer.Option(256, help="NEMPC population"),
    horizon: int = typer.Option(5, help="NEMPC horizon (model steps)"),
    duration: float = typer.Option(1.0, help="Simulated seconds per run"),
    repeats: int = typer.Option(3, help="Pairs of runs (off, on)"),
    threads: int = typer.Option(1, help="torch threads in the control loop"),
    json_out: Path | None = typer.Option(None, "--json", help="Also write the figures to this JSON file"),
) -> None:
    """Control-loop step time with live streaming on vs off (ratio of medians; target ≤ 1.05)."""
    if population < 8:
        fail("--population: must be at least 8")
    if horizon < 1:
        fail("--horizon: must be at least 1")
    if not 0 < duration <= 600:
        fail("--duration: must be in (0, 600] s")
    if repeats < 1:
        fail("--repeats: must be at least 1")
    if threads < 1:
        fail("--threads: must be at least 1")
    out = measure(population, horizon, duration, repeats, threads)
    typer.echo(f"{'metric':<24} {'off':>10} {'on':>10} {'on/off':>8}")
    for key, row in out["summary"].items():
        typer.echo(f"{key:<24} {row['off']:>10.2f} {row['on']:>10.2f} {row['ratio']:>8.3f}")
    c = out["per_frame"]
    typer.echo(
        f"sender thread CPU: {out['sender_cpu_fraction'] * 100:.2f} % of one core while streaming; "
        f"streaming threads' CPU = {out['streaming_threads_cpu_share'] * 100:.2f} % of the loop thread's"
    )
    typer.echo(
        f"per frame: loop-side call {c['call_us']:.2f} µs, encode {c['encode_us']:.1f} µs "
        f"({c['datagram_bytes']:.0f} B, sent ≤ 60 Hz from the sender thread)"
    )
    typer.echo(
        f"datagrams sent {out['datagrams_sent']}, frames drawn by the view {out['frames_drawn_by_view']}; "
        f"step time within 5 %: {out['within_5_percent']}"
    )
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(out, indent=2))


def register(cli: typer.Typer) -> None:
    """Add ``softmpc bench live`` to the shared bench group (``cli`` is unused: the group is shared)."""
    bench.command("live")(bench_live)
