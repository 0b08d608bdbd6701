"""Which model arithmetic a planner runs: ``precision="auto"`` and the CPU facts it rests on.

bfloat16 pays only where the hardware multiplies it natively: on x86 CPUs with AMX (``amx_bf16``) or AVX512-BF16
(``avx512_bf16``), and on CUDA devices that support it. Elsewhere (an AVX2-only CPU such as the AMD EPYC
without those flags) oneDNN emulates it, many times slower than float32. :func:`resolve_precision` therefore
turns ``"auto"`` into ``"bfloat16"`` only where it is native *and* a short probe of the planner's own rollout
model finds it faster than float32 at equal quality (the probed next states agree within
:data:`PROBE_TOLERANCE`); everywhere else into ``"float32"``. ``"float32"`` and ``"bfloat16"`` are taken as
given (``"bfloat16"`` forces the emulated path too). The planner records what it resolved to in its config, so
a run's record names the precision that ran.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

import torch

from core.state import N_INPUT, N_STATE

#: The /proc/cpuinfo flags that decide the model arithmetic (what ``softmpc bench nempc`` prints).
RELEVANT_FLAGS: tuple[str, ...] = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
#: Any of these means bfloat16 products run natively on the CPU.
NATIVE_BF16_FLAGS: tuple[str, ...] = ("avx512_bf16", "amx_bf16")
#: The largest relative difference of probed next states (bfloat16 vs float32, over the state's scale) that
#: still counts as equal quality.
PROBE_TOLERANCE = 0.02

Resolved = Literal["float32", "bfloat16"]


def read_cpuinfo(path: str | Path = "/proc/cpuinfo") -> tuple[str, frozenset[str]]:
    """(model name, flags) of the first CPU listed in ``path``; ("unknown", {}) where it cannot be read."""
    try:
        text = Path(path).read_text(errors="replace")
    except OSError:
        return "unknown", frozenset()
    model, flags = "unknown", frozenset[str]()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and model == "unknown":
            model = value.strip() or "unknown"
        elif key in ("flags", "Features") and not flags:
            flags = frozenset(value.split())
    return model, flags


@lru_cache(maxsize=1)
def _cpuinfo() -> tuple[str, frozenset[str]]:
    return read_cpuinfo()


def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags (/proc/cpuinfo; empty where the OS does not offer it)."""
    return _cpuinfo()[1]


def cpu_info() -> dict[str, Any]:
    """The facts a speed figure depends on: CPU model, the :data:`RELEVANT_FLAGS` (present or not), torch's CPU
    capability, torch version and intra-op threads, and whether bfloat16 is native here."""
    model, flags = _cpuinfo()
    return {
        "cpu_model": model,
        "cpu_flags": {f: f in flags for f in RELEVANT_FLAGS},
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_version": torch.__version__,
        "threads": torch.get_num_threads(),
        "bf16_native": native_bfloat16(torch.device("cpu")),
    }


def native_bfloat16(device: torch.device | str) -> bool:
    """True where bfloat16 products run natively on ``device``: a CUDA device that supports bfloat16, or a CPU
    with AMX or AVX512-BF16 (:data:`NATIVE_BF16_FLAGS` in its flags)."""
    dev = torch.device(device)
    if dev.type == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    if dev.type == "cpu":
        return any(f in cpu_flags() for f in NATIVE_BF16_FLAGS)
    return False


def resolve_precision(
    requested: str,
    device: torch.device | str,
    probe: Callable[[Resolved], tuple[float, torch.Tensor]] | None = None,
) -> Resolved:
    """The precision a planner runs: ``requested`` where it is ``"float32"`` or ``"bfloat16"``; for ``"auto"``,
    ``"bfloat16"`` where it is native on ``device`` and ``probe(p)`` → (seconds, next states) finds it faster
    than float32 with next states within :data:`PROBE_TOLERANCE`, else ``"float32"`` (also without a probe)."""
    if requested in ("float32", "bfloat16"):
        return requested  # type: ignore[return-value]
    if requested != "auto":
        raise ValueError(f"precision: {requested!r} is not float32, bfloat16 or auto")
    if probe is None or not native_bfloat16(device):
        return "float32"
    t32, x32 = probe("float32")
    t16, x16 = probe("bfloat16")
    scale = float(x32.abs().max()) + 1.0
    same = bool(torch.isfinite(x16).all()) and float((x16 - x32).abs().max()) <= PROBE_TOLERANCE * scale
    return "bfloat16" if same and t16 < t32 else "float32"


def rollout_probe(
    model: Any, device: torch.device, rows: int, steps: int = 2, repeats: int = 3
) -> Callable[[Resolved], tuple[float, torch.Tensor]]:
    """A short probe of ``model.step`` for :func:`resolve_precision`: ``rows`` members (the planner's batch)
    from a fixed seeded state (seed 0), ``steps`` steps per call; returns (median seconds of ``repeats`` calls
    after one warm-up, the last next states (rows, 8) in float32)."""
    g = torch.Generator().manual_seed(0)
    x0 = torch.zeros(rows, N_STATE)
    x0[:, :N_INPUT] = 8 + 392 * torch.rand(rows, N_INPUT, generator=g)
    x0 = x0.to(device)
    u = (8 + 392 * torch.rand(rows, N_INPUT, generator=g)).to(device)

    def run(precision: Resolved) -> tuple[float, torch.Tensor]:
        times: list[float] = []
        x = x0
        with torch.no_grad(), torch.autocast(device.type, torch.bfloat16, enabled=precision == "bfloat16"):
            for i in range(repeats + 1):
                if device.type == "cuda":
                    torch.cuda.synchronize(device)
                t0 = time.perf_counter()
                x = x0
                for _ in range(steps):
                    x = model.step(x, u).float()
                if device.type == "cuda":
                    torch.cuda.synchronize(device)
                if i:  # the first call warms up (weights cast, kernels chosen)
                    times.append(time.perf_counter() - t0)
        return statistics.median(times), x

    return run
