"""``softmpc bench nempc``: the speed of one NEMPC generation against the device's GEMM rate, in the same run.

roofline_ratio = generation time ÷ (model FLOP per generation ÷ measured GEMM rate): 1.0 means the generation
runs as fast as the model's matrix products could at the GEMM peak; the rest (elementwise work, the genetic
operators, per-op overhead) shows as the ratio above 1.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from core.control import NEMPC, NEMPCConfig
from core.state import default_x0
from core.version import code_revision

DEFAULT_DLMPC_DIR = Path(__file__).resolve().parents[3] / "shared" / "data" / "dlmpc"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def gemm_gflops(
    device: torch.device, dtype: torch.dtype, n: int = 2048, repeats: int = 5, precision: str = "float32"
) -> float:
    """Median GFLOP/s of an (n × n) @ (n × n) product in ``dtype`` on ``device``."""
    a = torch.randn(n, n, device=device).to(dtype)
    b = torch.randn(n, n, device=device).to(dtype)
    for _ in range(2):
        a @ b
    _sync(device)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        _sync(device)
        times.append(time.perf_counter() - t0)
    return 2.0 * n**3 / statistics.median(times) / 1e9


def bench_model(
    kind: Literal["surrogate", "combined", "analytical"], device: torch.device, dlmpc_dir: Path | None = None
) -> Any:
    """The paper-size model to benchmark: the published N_sim (+ N_err), or the batched analytical model."""
    from core.learning.loader import AnalyticalModelRef, PaperModelRef, load_model

    ref = AnalyticalModelRef() if kind == "analytical" else PaperModelRef(net=kind)
    return load_model(ref, device=str(device), paper_dir=dlmpc_dir or DEFAULT_DLMPC_DIR)


def bench_nempc(
    population: int = 1500,
    horizon: int = 5,
    model: Literal["surrogate", "combined", "analytical"] = "combined",
    *,
    device: str = "cpu",
    dtype: Literal["float32", "bfloat16"] = "float32",
    knots: int = 1,
    repeats: int = 20,
    threads: int | None = None,
    dlmpc_dir: Path | None = None,
    fuse: bool = True,
) -> dict[str, Any]:
    """Median time of one generation and the figures around it (one JSON-able dict).

    With ``fuse`` (the controller's default) and a model the fused inference path applies to
    (:mod:`core.learning.fused`), the unfused controller is timed too, interleaved with the fused one in the same
    run, as the baseline: ``unfused_generation_ms`` and ``fused_speedup``. FLOP are always counted on the model
    as it is (the fused path's padding is not counted as useful work).
    """
    if threads is not None:
        torch.set_num_threads(threads)
    dev = torch.device(device)
    net = bench_model(model, dev, dlmpc_dir)
    cfg = NEMPCConfig(
        population=population, horizon=horizon, knots=min(knots, horizon), precision=dtype, fuse=fuse
    )
    ctrl = NEMPC(net, cfg, dev)
    fused = ctrl.rollout_model is not net
    ctrls = {"main": ctrl}
    if fused:
        ctrls["unfused"] = NEMPC(net, cfg.model_copy(update={"fuse": False}), dev)
    rng = np.random.default_rng(0)
    x0 = default_x0()
    x0[:4] = 200.0
    goal = np.zeros(8)
    goal[6:] = (0.4, -0.3)
    for c in ctrls.values():
        c.reset(x0)
        for _ in range(3):
            c.step(x0, goal)
    times: dict[str, list[float]] = {k: [] for k in ctrls}
    for _ in range(repeats):
        x = x0.copy()
        x[6:] += rng.normal(0, 0.05, 2)
        for k, c in ctrls.items():  # interleaved: both see the same machine load
            _sync(dev)
            t0 = time.perf_counter()
            c.step(x, goal)
            _sync(dev)
            times[k].append(time.perf_counter() - t0)
    gen_s = statistics.median(times["main"])
    flop = ctrl.generation_flops()
    tdtype = torch.bfloat16 if dtype == "bfloat16" else torch.float32
    gemm = gemm_gflops(dev, tdtype)
    return {
        "population": population,
        "horizon": horizon,
        "model": model,
        "device": str(dev),
        "dtype": dtype,
        "threads": torch.get_num_threads(),
        "generation_ms": gen_s * 1e3,
        "generation_ms_p90": float(np.percentile(times["main"], 90)) * 1e3,
        "fused": fused,
        "unfused_generation_ms": statistics.median(times["unfused"]) * 1e3 if fused else None,
        "fused_speedup": statistics.median(times["unfused"]) / gen_s if fused else None,
        "model_gflop_per_generation": None if flop is None else flop / 1e9,
        "gemm_gflops": gemm,
        "roofline_ratio": None if flop is None else gen_s / (flop / (gemm * 1e9)),
        "rollouts_per_s": population / gen_s,
        "repeats": repeats,
        "code_revision": code_revision(),
    }
