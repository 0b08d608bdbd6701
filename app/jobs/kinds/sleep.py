"""The ``sleep`` job kind: a diagnostic (harmless, no science). It sleeps in steps, reports progress, writes
``metrics_per_step`` metric points per step and appends a line per step to ``partial.txt``; it can be told to
fail at a step. The tests use it to exercise supervision (cancel, kill, lease loss, restart)."""

from __future__ import annotations

import math
import time
from typing import Any

from app.jobs.context import JobContext
from core.progress import ProgressEvent


def run_sleep(ctx: JobContext) -> dict[str, Any]:
    p = ctx.params
    steps = int(p.get("steps", 10))
    seconds = float(p.get("seconds", 1.0))
    per_step = int(p.get("metrics_per_step", 1))
    fail_at = p.get("fail_at_step")
    partial = ctx.artifact_dir / "partial.txt"
    t0 = time.monotonic()
    for i in range(steps):
        time.sleep(seconds / steps)
        with partial.open("a") as f:
            f.write(f"step {i}\n")
        for k in range(per_step):
            ctx.metric("value", i * per_step + k, math.sin(0.1 * (i * per_step + k)))
        if fail_at is not None and i == int(fail_at):
            raise RuntimeError(f"diagnostic failure at step {i}")
        done = (i + 1) / steps
        elapsed = time.monotonic() - t0
        ctx.progress(ProgressEvent(done, f"step {i + 1}/{steps}", elapsed * (1 - done) / done, {"step": i}))
        ctx.log.info("sleep step %d/%d", i + 1, steps)
    return {"metrics": {"steps": steps, "seconds": seconds}}
