"""``softmpc bench nempc``: the speed of one NEMPC generation against the device's GEMM rate, in the same run.

roofline_ratio = generation time ÷ (model FLOP per generation ÷ GEMM rate): 1.0 means the generation runs as fast
as the model's matrix products could at the GEMM rate; the rest (elementwise work, the genetic operators, per-op
overhead) shows as the ratio above 1.

The GEMM rate is an honest limit for this model on this machine: the product at the model's own hidden-layer
shape, (P × H) @ (H × H) (P the population, H the widest layer's width: 1500 × 505 @ 505 × 505 for the paper's
nets), and at the aligned width H' the fused path pads it to (H + 1 up to a multiple of 64: 512), in the run's
dtype and threads, through the kernels torch offers on the CPU (``torch.mm`` → MKL; oneDNN with the weight
packed once; and two products of either side by side on half the threads each, as the fused path runs its
two nets); the fastest of these (GFLOP/s of each product's own FLOP) is taken. It is timed in every repeat right after
the generations (interleaved, so both see the same load), and the ratio is the median of the per-repeat ratios.
Every FLOP of the model is charged at that rate, the skinny first and last layers too (which run slower in
practice), so the limit is strict. The square 2048³ GEMM of earlier versions is kept as
``gemm_gflops_square`` for comparison.
"""

from __future__ import annotations

import statistics
import time
from concurrent.futures import ThreadPoolExecutor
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


def hidden_shape(model: Any) -> tuple[int, int] | None:
    """(in, out) of the model's largest ``nn.Linear`` (by in × out; the hidden layer), None without one."""
    best: tuple[int, int] | None = None
    mods = model.modules() if isinstance(model, torch.nn.Module) else []
    for m in mods:
        if isinstance(m, torch.nn.Linear) and (
            best is None or m.in_features * m.out_features > best[0] * best[1]
        ):
            best = (m.in_features, m.out_features)
    return best


def _side_by_side(pool: ThreadPoolExecutor, threads: int, here: Any, there: Any) -> Any:
    """A call running ``here()`` on the caller's thread and ``there()`` on ``pool``'s one thread at once, each on
    half of ``threads`` torch threads; the caller's thread count is restored after."""
    half = threads // 2

    def in_pool() -> None:
        if torch.get_num_threads() != half:
            torch.set_num_threads(half)
        there()

    def pair() -> None:
        torch.set_num_threads(half)
        try:
            other = pool.submit(in_pool)
            here()
            other.result()
        finally:
            torch.set_num_threads(threads)

    return pair


class ShapeGemm:
    """The GEMM (rows × k) @ (k × n) in ``dtype`` on ``device``, through each kernel available there.

    ``time()`` → {kernel: seconds per product} over ``calls`` back-to-back calls each (kernels: ``mm``; on a CPU
    with oneDNN ``onednn`` — the weight packed once, no bias, no post-op — and, on two or more threads,
    ``onednn_pair`` and ``mm_pair``: two such products side by side on two Python threads with half the threads
    each, the way the fused path runs its two nets). Operands are drawn from a generator seeded with 0.
    """

    def __init__(
        self, rows: int, k: int, n: int, device: torch.device, dtype: torch.dtype, calls: int = 4
    ) -> None:
        g = torch.Generator().manual_seed(0)
        self.rows, self.k, self.n, self.calls, self.device = rows, k, n, calls, device
        self.a = torch.randn(rows, k, generator=g).to(device, dtype)
        w = torch.randn(n, k, generator=g).to(device, dtype)  # (out, in), as nn.Linear keeps it
        self.b = w.t().contiguous()
        self.out = torch.empty(rows, n, device=device, dtype=dtype)
        self.kernels: dict[str, Any] = {"mm": lambda: torch.mm(self.a, self.b, out=self.out)}
        #: products per kernel call (1, or 2 for the side-by-side pair)
        self._per_call: dict[str, int] = {}
        if device.type == "cpu" and torch.backends.mkldnn.is_available():
            try:
                packed = torch.ops.mkldnn._reorder_linear_weight(w, rows)
                linear = torch.ops.mkldnn._linear_pointwise

                def onednn() -> None:
                    linear(self.a, packed, None, "none", [], "")

                onednn()
                self.kernels["onednn"] = onednn
                threads = torch.get_num_threads()
                if threads >= 2:  # two products side by side, half the threads each (as the fused path runs)
                    pool = ThreadPoolExecutor(1, thread_name_prefix="gemm-pair")
                    out2 = torch.empty_like(self.out)
                    pairs = {
                        "onednn_pair": (onednn, onednn),
                        "mm_pair": (
                            lambda: torch.mm(self.a, self.b, out=self.out),
                            lambda: torch.mm(self.a, self.b, out=out2),
                        ),
                    }
                    for name, (here, there) in pairs.items():
                        self.kernels[name] = _side_by_side(pool, threads, here, there)
                        self.kernels[name]()
                        self._per_call[name] = 2
            except (RuntimeError, AttributeError, NotImplementedError):
                pass
        for fn in self.kernels.values():
            fn()

    @property
    def flop(self) -> float:
        return 2.0 * self.rows * self.k * self.n

    def time(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for name, fn in self.kernels.items():
            _sync(self.device)
            t0 = time.perf_counter()
            for _ in range(self.calls):
                fn()
            _sync(self.device)
            out[name] = (time.perf_counter() - t0) / (self.calls * self._per_call.get(name, 1))
        return out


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
    dtype: Literal["float32", "bfloat16", "auto"] = "float32",
    knots: int = 1,
    repeats: int = 20,
    threads: int | None = None,
    dlmpc_dir: Path | None = None,
    fuse: bool = True,
    square: int | None = 2048,
    ablation: bool = False,
    bundle: Path | None = None,
) -> dict[str, Any]:
    """Median time of one generation and the figures around it (one JSON-able dict).

    ``bundle``: a trained model's folder (e.g. a reproduce's ``models/combined``) instead of the paper-size
    ``model``; ``model`` then reports the bundle's kind and ``bundle`` its path.

    With ``fuse`` (the controller's default) and a model the fused inference path applies to
    (:mod:`core.learning.fused`), the unfused controller is timed too, interleaved with the fused one in the same
    run, as the baseline: ``unfused_generation_ms`` and ``fused_speedup``. FLOP are always counted on the model
    as it is (the fused path's padding is not counted as useful work). The GEMM at the model's hidden shape is
    timed in every repeat after the generations (the module docstring); ``roofline_ratio`` is the median of the
    per-repeat ratios, ``roofline_ratio_range`` their (min, max); ``square``: the side of the square GEMM also
    timed once for comparison (``gemm_gflops_square``; None: not timed). ``ablation``: the fused path as it was
    before the packed one (portable ``torch.mm`` path in 768-row blocks, every operation on every thread) is
    timed too, interleaved: ``before_generation_ms``, ``before_roofline_ratio``, ``speedup_vs_before``. ``precision`` is what the planner ran
    (``dtype="auto"`` resolved), ``dtype`` what was asked. The CPU's model, flags and torch's version are
    included (:func:`core.control.precision.cpu_info`).
    """
    from core.control.precision import cpu_info

    if threads is not None:
        torch.set_num_threads(threads)
    dev = torch.device(device)
    if bundle is not None:
        from core.learning.loader import BundleModelRef, load_model

        net = load_model(BundleModelRef(path=str(bundle)), device=str(dev)).eval()
        label = str(getattr(net, "kind", "bundle"))
    else:
        label = model
        net = bench_model(model, dev, dlmpc_dir)
    cfg = NEMPCConfig(
        population=population, horizon=horizon, knots=min(knots, horizon), precision=dtype, fuse=fuse
    )
    ctrl = NEMPC(net, cfg, dev)
    precision = ctrl.precision
    fused = ctrl.rollout_model is not net
    ctrls = {"main": ctrl}
    if fused:
        ctrls["unfused"] = NEMPC(net, ctrl.config.model_copy(update={"fuse": False}), dev)
        if ablation:
            before = NEMPC(net, ctrl.config, dev)
            before.rollout_model.packed = False  # type: ignore[attr-defined]
            before.rollout_model.chunk_rows = 768  # type: ignore[attr-defined]
            before.serial_bookkeeping = False  # type: ignore[attr-defined]
            ctrls["before"] = before
    tdtype = torch.bfloat16 if precision == "bfloat16" else torch.float32
    shape = hidden_shape(net)
    gemms: list[ShapeGemm] = []
    if (
        shape is not None
    ):  # the hidden product at the model's width, and at the aligned width the fused path pads to
        gemms.append(ShapeGemm(population, *shape, dev, tdtype))
        k_pad, n_pad = (-(-(w + 1) // 64) * 64 for w in shape)
        if (k_pad, n_pad) != shape:
            gemms.append(ShapeGemm(population, k_pad, n_pad, dev, tdtype))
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
    #: per repeat, GFLOP/s of each kernel at each shape ("onednn 512": oneDNN at P × 512 @ 512 × 512)
    gemm_rate: dict[str, list[float]] = {f"{k} {g.n}": [] for g in gemms for k in g.kernels}
    for _ in range(repeats):
        x = x0.copy()
        x[6:] += rng.normal(0, 0.05, 2)
        for k, c in ctrls.items():  # interleaved: both see the same machine load
            _sync(dev)
            t0 = time.perf_counter()
            c.step(x, goal)
            _sync(dev)
            times[k].append(time.perf_counter() - t0)
        for g in gemms:  # and the GEMM right after, under the same load
            for k, t in g.time().items():
                gemm_rate[f"{k} {g.n}"].append(g.flop / t / 1e9)
    gen_s = statistics.median(times["main"])
    flop = ctrl.generation_flops()
    square_rate = gemm_gflops(dev, tdtype, n=square) if square else None
    rates = {k: statistics.median(v) for k, v in gemm_rate.items()}
    if gemms:
        best = [max(rs) for rs in zip(*gemm_rate.values(), strict=True)]  # the fastest GEMM in each repeat
        rate = statistics.median(best)
        per_repeat = (
            {k: [g / (flop / (b * 1e9)) for g, b in zip(ts, best, strict=True)] for k, ts in times.items()}
            if flop
            else {}
        )
        ratios = per_repeat.get("main", [])
    else:  # no linear layer (the analytical model): the square GEMM is the only rate there is
        rate = square_rate if square_rate is not None else gemm_gflops(dev, tdtype)
        per_repeat = {k: [g / (flop / (rate * 1e9)) for g in ts] for k, ts in times.items()} if flop else {}
        ratios = per_repeat.get("main", [])
    return {
        "population": population,
        "horizon": horizon,
        "model": label,
        "bundle": None if bundle is None else str(bundle),
        "device": str(dev),
        "device_name": torch.cuda.get_device_name(dev) if dev.type == "cuda" else cpu_info()["cpu_model"],
        "dtype": dtype,
        "precision": precision,
        "threads": torch.get_num_threads(),
        "generation_ms": gen_s * 1e3,
        "generation_ms_p90": float(np.percentile(times["main"], 90)) * 1e3,
        "generation_ms_range": [min(times["main"]) * 1e3, max(times["main"]) * 1e3],
        "fused": fused,
        #: the fused packed path's hidden-product kernel that ran ("onednn" or "mm"; None: another path)
        "fused_kernel": getattr(ctrl.rollout_model, "kernel_chosen", None) if fused else None,
        "unfused_generation_ms": statistics.median(times["unfused"]) * 1e3 if fused else None,
        "fused_speedup": statistics.median(times["unfused"]) / gen_s if fused else None,
        "model_gflop_per_generation": None if flop is None else flop / 1e9,
        "gemm_shape": [gemms[0].rows, gemms[0].k, gemms[0].n] if gemms else None,
        "gemm_shapes": [[g.rows, g.k, g.n] for g in gemms],
        "gemm_gflops": rate,
        "gemm_gflops_by_kernel": rates,
        "gemm_gflops_square": square_rate,
        "roofline_ratio": statistics.median(ratios) if ratios else None,
        "roofline_ratio_range": [min(ratios), max(ratios)] if ratios else None,
        **(
            {
                "before_generation_ms": statistics.median(times["before"]) * 1e3,
                "before_roofline_ratio": statistics.median(per_repeat["before"]) if flop else None,
                "speedup_vs_before": statistics.median(times["before"]) / gen_s,
            }
            if "before" in times
            else {}
        ),
        "rollouts_per_s": population / gen_s,
        "repeats": repeats,
        "load_avg_1min": _load_avg(),
        **{k: v for k, v in cpu_info().items() if k != "threads"},
        "code_revision": code_revision(),
    }


#: What ``softmpc bench nempc`` says instead of a bfloat16 figure on a CPU that would emulate it.
BF16_SKIPPED = "bfloat16: emulated on this CPU, skipped (use --dtype bfloat16 to force)"


def bench_nempc_suite(
    dtype: Literal["float32", "bfloat16", "auto"] = "auto", **kwargs: Any
) -> dict[str, Any]:
    """``softmpc bench nempc``: ``dtype="auto"`` runs float32, and bfloat16 only where it is native on the device
    (never an emulated bfloat16 run unless ``dtype="bfloat16"`` forces it). The first run's figures at the top
    level (as :func:`bench_nempc`), every run under ``runs`` by dtype, and ``bfloat16_skipped``: the reason, or
    None. ``kwargs`` go to :func:`bench_nempc`."""
    from core.control.precision import native_bfloat16

    native = native_bfloat16(torch.device(kwargs.get("device", "cpu")))
    wanted = ["float32", "bfloat16"] if dtype == "auto" else [dtype]
    skipped = None
    if dtype == "auto" and not native:
        wanted, skipped = ["float32"], BF16_SKIPPED
    runs = {d: bench_nempc(dtype=d, **kwargs) for d in wanted}  # type: ignore[arg-type]
    return {**runs[wanted[0]], "runs": runs, "bfloat16_skipped": skipped}


def _load_avg() -> float | None:
    try:
        import os

        return float(os.getloadavg()[0])
    except (OSError, AttributeError):
        return None
