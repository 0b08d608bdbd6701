"""``softmpc bench ray``: the Ray executor's fan-out speed-up and its overhead against the local executor."""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path
from typing import Any

import typer

from app.cli.common import bench, fail


def _job_wall_s(settings: Any, params: dict[str, Any]) -> tuple[float, str]:
    """Wall time of one dataset job from enqueue to terminal state under a fresh supervisor."""
    from app.db.engine import Database
    from app.db.migrate import upgrade
    from app.db.models import Dataset as DatasetRecord
    from app.db.models import Job
    from app.jobs import store
    from app.jobs.supervisor import Supervisor

    upgrade(settings.db_url)
    db = Database(settings.db_url)
    sup = Supervisor(db, settings, poll_s=0.05)
    sup.start()
    try:
        t0 = time.perf_counter()
        with db.write() as s:
            rec = DatasetRecord(name="bench", params=params, plant=params["plant"], status="queued")
            s.add(rec)
            s.flush()
            job_id = store.enqueue(s, "dataset", params, rec).id
        sup.wake()
        while True:
            with db.read() as s:
                job = s.get(Job, job_id)
                assert job is not None
                if job.status in {"succeeded", "failed", "cancelled", "lost"}:
                    return time.perf_counter() - t0, job.status
            time.sleep(0.05)
    finally:
        sup.stop()
        db.dispose()


def bench_ray(
    runs: int = typer.Option(12, min=1, help="Runs of the fan-out dataset."),
    duration_s: float = typer.Option(10.0, min=0.1, help="Seconds per run."),
    plant: str = typer.Option("analytical", help="analytical | rig"),
    repeat: int = typer.Option(2, min=1, help="Best of this many timings per fan-out width."),
    out: Path | None = typer.Option(None, help="Also write the figures as JSON here."),
) -> None:
    """Fan-out speed-up (1 chunk vs 2 on a local 2-CPU Ray, same dataset, warm workers, best of ``repeat``)
    and the wall time of a smoke dataset job (enqueue → succeeded) with the local executor and with Ray."""
    if plant not in ("analytical", "rig"):
        fail("--plant: must be 'analytical' or 'rig'")
    try:
        import ray
    except ImportError:
        fail("ray: not installed (pip install -e '.[ray]')")
    from app.jobs.ray_executor import connect, ray_map
    from app.settings import Settings
    from core.data.fanout import generate_fanout
    from core.data.generate import generate_dataset
    from core.data.presets import DATASET_PRESETS

    address = connect(None, num_cpus=2)
    fig: dict[str, Any] = {"runs": runs, "duration_s": duration_s, "plant": plant}
    t0 = time.perf_counter()
    generate_dataset(plant, runs, duration_s, 0)
    fig["local_serial_s"] = time.perf_counter() - t0
    # warm both Ray workers up (process start, imports) so that neither measurement pays for it
    generate_fanout(plant, 2, 0.1, 0, chunks=2, map_chunks=lambda f, i: ray_map(f, i))
    for chunks in (1, 2):
        best = float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter()
            generate_fanout(plant, runs, duration_s, 0, chunks=chunks, map_chunks=lambda f, i: ray_map(f, i))
            best = min(best, time.perf_counter() - t0)
        fig[f"ray_{chunks}_worker_s"] = best
    fig["speedup_2_vs_1"] = fig["ray_1_worker_s"] / fig["ray_2_worker_s"]
    smoke_runs, smoke_s = DATASET_PRESETS["smoke"]["analytical"]
    params = {"plant": "analytical", "runs": smoke_runs, "duration_s": smoke_s, "seed": 0}
    for executor in ("local", "ray"):
        with tempfile.TemporaryDirectory() as d:
            settings = Settings(
                data_dir=Path(d), device="cpu", workers=1, live=False, executor=executor, ray_address=address
            )
            wall, status = _job_wall_s(settings, params)
            if status != "succeeded":
                fail(f"executor: the {executor} smoke job ended {status}")
            fig[f"smoke_job_{executor}_s"] = wall
    fig["ray_overhead_s"] = fig["smoke_job_ray_s"] - fig["smoke_job_local_s"]
    ray.shutdown()
    text = json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in fig.items()}, indent=2)
    typer.echo(text)
    if out is not None:
        out.write_text(text)


def register(cli: typer.Typer) -> None:
    """Add this area's commands to ``cli``."""
    bench.command("ray")(bench_ray)
