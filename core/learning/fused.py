"""A fused inference path for the controller: N_sim and N_err of the public architecture in one pass.

The combined model x̂' = x + N_sim(x, u) + N_err(x, u) of two single-path 12 → H → H → 8 networks
(:class:`~core.learning.dlmpc.PublicNet`, the paper's published architecture) costs six small matrix products, four
normalisations and two de-normalisations per step when evaluated net by net. :class:`FusedPublicStep` folds each
net's input standardisation into its first layer and its output scaling into its last, evaluates both nets' first
layers as one product, and sums the last layers into one accumulator, with in-place activations:

    h1 = act(z W1)                   (B, N·H')   z = [u, x, 1] raw (B, 13), N nets side by side
    h2_n = act(h1[:, n-th block] W2_n)  (B, H')
    Δx = Σ_n h2_n W3_n                 (B, 8)

The biases ride inside the products (a constant-1 input and a constant-1 hidden unit per layer) and the width
H + 1 is zero-padded to a multiple of 64 (505 + 1 → H' = 512).

On the CPU in float32 (no autocast, no gradient) the products go through oneDNN with **weights packed once**
(``torch.ops.mkldnn._reorder_linear_weight``, the blocked layout its kernels read, as inductor's CPU freezing
does), the LeakyReLU **fused into the product** as a post-op and the second net's last layer **accumulated onto
the first's**: six kernel calls per step, each over the whole population (one block), no separate activation
pass, no copy of a sliced activation. Which kernel is faster for the square hidden product, oneDNN's or MKL's
``torch.mm`` (its activation then a separate in-place pass), differs between CPUs and even between VMs of one
type; ``hidden_kernel="auto"`` times both once per process and batch size and keeps the faster. With two nets and two or more threads the nets run **side by side**, each
on its own thread (half the threads each; the second on one worker thread per process), joined once per step;
otherwise the skinny first and last products run on one thread and only the square hidden one on all
(:mod:`core.parallel`). Both because on a loaded 2-core machine every parallel region costs a scheduling
quantum when the other thread is descheduled: fewer synchronisations win. Where oneDNN is missing or its self-check at packing
fails, the same algebra runs through ``torch.mm`` (the portable path, also the GPU's and autocast's). What
this buys is measured by ``softmpc bench nempc``, which times the unfused controller beside it in the same run
(docs/control.md).

It is exact up to float rounding (the algebra is the same; tested against the unfused model) and only ever used
for inference (``step``, no gradient). :func:`fuse_for_inference` returns it for the models it applies to — a
:class:`~core.learning.dlmpc.DlmpcModel`, or a :class:`~core.learning.networks.StepModel` whose base and error nets
are PublicNets of one hidden size and that takes no state history — and ``None`` for every other model, which the
controller then calls as it is.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Literal

import torch
from torch import nn
from torch.nn import functional as F

from core.parallel import intra_op_threads
from core.state import ANGLES, N_INPUT, N_STATE, PRESSURES


def _folded(net: Any) -> tuple[torch.Tensor, ...]:
    """(W1 (12, H)ᵀ-folded, b1 (H,), W2ᵀ (H, H), b2 (H,), W3ᵀ (H, 8) scaled, b3 (8,) scaled) of one PublicNet."""
    w1 = net.linear[0].weight.detach().double()  # (H, 12) on z̃ = [ũ, x̃]
    b1 = net.linear[0].bias.detach().double()
    mean = torch.cat([net.action_mean, net.state_mean]).detach().double()
    std = torch.cat([net.action_std, net.state_std]).detach().double()
    w1f = w1 / std  # z̃ = (z − m)/s  ⇒  W z̃ = (W/s) z − (W/s) m
    b1f = b1 - w1f @ mean
    lin2 = net.hidden[0][1]
    w2, b2 = lin2.weight.detach().double(), lin2.bias.detach().double()
    w3, b3 = net.out.weight.detach().double(), net.out.bias.detach().double()  # (8, H)
    out_std = net.output_std.detach().double()
    out_mean = net.output_mean.detach().double()
    w3f = w3 * out_std[:, None]
    b3f = b3 * out_std + out_mean
    return w1f.T, b1f, w2.T, b2, w3f.T, b3f


def _packed_agrees(packed: Any, portable: Any) -> bool:
    """The one-time self-check of a packed oneDNN path: ``packed(x, u)`` and ``portable(x, u)`` (Δx (B, 8)) on 7
    seeded rows (inputs in 8–400 kPa) agree within 1e-4 of the output's scale, and the packed one is finite."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(7, N_STATE, generator=g)
    u = 8 + 392 * torch.rand(7, N_INPUT, generator=g)
    with torch.no_grad():
        got, want = packed(x, u), portable(x, u)
    scale = float(want.abs().max()) + 1.0
    return bool(torch.isfinite(got).all()) and float((got - want).abs().max()) <= 1e-4 * scale


class FusedPublicStep(nn.Module):
    """N stacked PublicNets as one batched one-step model: ``step(x: (B, 8), u: (B, 4) kPa) -> (B, 8)``.

    ``nets``: the PublicNets whose outputs are summed (N_sim, and N_err when present); ``negative_slope``: their
    LeakyReLU's; ``guards``: an optional :class:`~core.learning.config.GuardConfig` applied to the next state as
    :meth:`core.learning.networks.StepModel.step` does. Weights are folded in float64, then stored in the first
    net's dtype and device. ``chunk_rows`` > 0: the portable path takes the batch in blocks of that many rows
    (0: one block); ``packed``: the oneDNN packed-weight path on the CPU in float32 (None: wherever available;
    False: never, the portable path); ``hidden_kernel``: the packed path's hidden product, ``"onednn"`` (packed
    weight, activation fused), ``"mm"`` (``torch.mm``, MKL, activation after) or ``"auto"``: the faster of the two
    here, timed once per process and batch size (``kernel_chosen`` says which ran).
    """

    dt: float
    w1: torch.Tensor
    w2: torch.Tensor
    w3: torch.Tensor

    def __init__(
        self,
        nets: Sequence[Any],
        *,
        dt: float,
        negative_slope: float = 0.01,
        guards: Any | None = None,
        pad_to: int = 64,
        chunk_rows: int = 0,
        packed: bool | None = None,
        hidden_kernel: str = "auto",
    ) -> None:
        super().__init__()
        if not nets:
            raise ValueError("nets: at least one network")
        ref = nets[0].linear[0].weight
        parts = [_folded(n) for n in nets]
        n = len(nets)
        h = parts[0][2].shape[0]
        # Every layer's bias rides in its product: the input gets a constant-1 column and each hidden layer a
        # constant-1 unit (weight 1 from the previous one; act(1) = 1), whose outgoing row holds the next layer's
        # bias. No broadcast-and-copy of a bias per product. The width H + 1 is zero-padded to a multiple of
        # ``pad_to`` (505 + 1 → 512): padded units are 0 after the activation and meet zero weights, so nothing
        # changes but the kernels run on aligned shapes (``softmpc bench nempc`` measures it).
        hp = h + 1 + ((-(h + 1)) % pad_to if pad_to > 1 else 0)
        one = hp - 1  # the constant-1 unit of each hidden layer
        n_in = N_STATE + N_INPUT
        w1 = torch.zeros(n_in + 1, n * hp, dtype=torch.float64)
        w2 = torch.zeros(n, hp, hp, dtype=torch.float64)
        w3 = torch.zeros(n, hp, N_STATE, dtype=torch.float64)
        for i, (w1f, b1f, w2t, b2, w3f, b3f) in enumerate(parts):
            c = i * hp
            w1[:n_in, c : c + h] = w1f
            w1[n_in, c : c + h] = b1f
            w1[n_in, c + one] = 1.0
            w2[i, :h, :h] = w2t
            w2[i, one, :h] = b2
            w2[i, one, one] = 1.0
            w3[i, :h] = w3f
            w3[i, one] = b3f
        self.hidden = hp
        self.chunk_rows = int(chunk_rows)
        self.register_buffer("w1", w1.to(ref.device, ref.dtype).contiguous())  # (13, N·hp) on [u, x, 1]
        self.register_buffer("w2", w2.to(ref.device, ref.dtype).contiguous())  # (N, hp, hp)
        self.register_buffer("w3", w3.to(ref.device, ref.dtype).contiguous())  # (N, hp, 8)
        self.n_nets = n
        #: the weights cast to an autocast dtype, made on first use (bfloat16 rollouts)
        self._cast: dict[torch.dtype, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}
        self.dt = float(dt)
        self.negative_slope = float(negative_slope)
        self.guards = guards if guards is not None and getattr(guards, "enabled", False) else None
        self.packed = packed
        if hidden_kernel not in ("auto", *HIDDEN_KERNELS):
            raise ValueError(
                f"hidden_kernel: one of auto, {', '.join(HIDDEN_KERNELS)}; got {hidden_kernel!r}"
            )
        self.hidden_kernel = hidden_kernel
        #: the hidden product's kernel the packed path last ran ("onednn" or "mm"); None before its first call
        self.kernel_chosen: str | None = None
        #: the packed weights per net ((K1, K2, K3, W2) each), made on first use; False: unavailable here
        self._pack: list[tuple[torch.Tensor, ...]] | Literal[False] | None = None
        #: the (B, 13) input buffer [u, x, 1] of the packed path, kept per batch size (no per-step allocation)
        self._z: torch.Tensor | None = None

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)  # packed (opaque) weights are not picklable: they are made again on use
        state["_pack"], state["_z"] = None, None
        return state

    def delta(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Summed change of state (B, 8) over dt from x: (B, 8) and u: (B, 4) kPa.

        On the CPU in float32: the packed oneDNN path over the whole batch (where available). Otherwise the
        portable ``torch.mm`` path, on the CPU in blocks of ``chunk_rows`` rows where that is > 0 (a block's
        activations then stay in cache between the layers), else in one pass.
        """
        n = x.shape[0]
        packed = self._packed_weights(x, u)
        if packed is not None:
            return self._delta_packed(packed, x, u)
        if x.device.type != "cpu" or n <= self.chunk_rows or self.chunk_rows <= 0:
            return self._delta(x, u)
        out = torch.empty(n, N_STATE, device=x.device, dtype=self.w1.dtype)
        for i in range(0, n, self.chunk_rows):  # a handful of row blocks, never a loop over members
            out[i : i + self.chunk_rows] = self._delta(x[i : i + self.chunk_rows], u[i : i + self.chunk_rows])
        return out

    def _packed_weights(self, x: torch.Tensor, u: torch.Tensor) -> list[tuple[torch.Tensor, ...]] | None:
        """The packed weights where the packed path applies to this call (CPU, float32 weights and inputs, no
        autocast, no gradient wanted), else None. Packed once, on first use, and checked once against the
        portable path on a few rows (within float rounding); any failure there turns the packed path off."""
        if (
            self.packed is False
            or self._pack is False
            or x.device.type != "cpu"
            or self.w1.dtype != torch.float32
            or x.dtype != torch.float32
            or torch.is_autocast_enabled("cpu")
            or (torch.is_grad_enabled() and (x.requires_grad or u.requires_grad))
        ):
            return None
        if self._pack is None:
            self._pack = self._make_packed()
        return self._pack if isinstance(self._pack, list) else None

    def _make_packed(self) -> list[tuple[torch.Tensor, ...]] | Literal[False]:
        if not torch.backends.mkldnn.is_available():
            return False
        try:
            hp, rows = self.hidden, 1500  # the packing's batch hint: the paper's population
            reorder = torch.ops.mkldnn._reorder_linear_weight
            pack: list[tuple[torch.Tensor, ...]] = [
                (
                    reorder(self.w1[:, i * hp : (i + 1) * hp].t().contiguous(), rows),  # (hp, 13) out × in
                    reorder(self.w2[i].t().contiguous(), rows),  # (hp, hp)
                    reorder(self.w3[i].t().contiguous(), rows),  # (8, hp)
                    self.w2[i],  # (hp, hp) in × out: the hidden product through torch.mm (MKL)
                )
                for i in range(self.n_nets)
            ]
            for kernel in HIDDEN_KERNELS:
                if not _packed_agrees(lambda x, u, k=kernel: self._delta_packed(pack, x, u, k), self._delta):
                    return False
        except (RuntimeError, AttributeError, NotImplementedError):  # no oneDNN kernel for this build / CPU
            return False
        return pack

    def _chosen_kernel(self, pack: list[tuple[torch.Tensor, ...]], n: int) -> str:
        """The hidden product's kernel for a batch of ``n`` rows at this thread count: ``hidden_kernel`` where it
        names one, else (``"auto"``) the faster of oneDNN and MKL timed once per process on a batch of that
        size (:func:`_pick_kernel`), the same for every step after (kept in ``kernel_chosen``)."""
        if self.hidden_kernel != "auto":
            self.kernel_chosen = self.hidden_kernel
            return self.hidden_kernel
        key = (self.hidden, self.n_nets, n, torch.get_num_threads())
        kernel = _KERNEL_CHOICE.get(key)
        if kernel is None:
            g = torch.Generator().manual_seed(0)
            x = torch.randn(n, N_STATE, generator=g)
            u = 8 + 392 * torch.rand(n, N_INPUT, generator=g)
            kernel = _KERNEL_CHOICE.setdefault(
                key,
                _pick_kernel({k: (lambda k=k: self._delta_packed(pack, x, u, k)) for k in HIDDEN_KERNELS}),
            )
        self.kernel_chosen = kernel
        return kernel

    def _delta_packed(
        self,
        pack: list[tuple[torch.Tensor, ...]],
        x: torch.Tensor,
        u: torch.Tensor,
        kernel: str | None = None,
    ) -> torch.Tensor:
        """Δx (B, 8) through the packed weights: per net act(z K1) → act(· K2) → · K3 (:func:`_net_chain`), the
        hidden product through ``kernel`` (None: :meth:`_chosen_kernel`), the nets' outputs summed (N_sim's +
        N_err's). Two nets on two or more threads run side by side, one per thread."""
        n = x.shape[0]
        if kernel is None:
            kernel = self._chosen_kernel(pack, n)
        z = self._z
        if z is None or z.shape[0] != n:
            z = self._z = torch.empty(n, N_STATE + N_INPUT + 1)
            z[:, -1] = 1.0
        z[:, :N_INPUT] = u
        z[:, N_INPUT : N_INPUT + N_STATE] = x
        threads = torch.get_num_threads()
        slope = self.negative_slope
        if len(pack) == 2 and threads >= 2:
            # the two nets side by side, one per thread (half the threads each), joined once per step: on a
            # loaded machine one join costs what one barrier does, where the chains' six products cost six
            per_net = threads // 2
            with intra_op_threads(per_net):
                second = _net_worker().submit(_in_worker, per_net, _net_chain, pack[1], z, slope, kernel)
                try:
                    out = _net_chain(pack[0], z, slope, kernel)
                finally:
                    other = second.result()
            return out.add_(other)  # Δ_sim + Δ_err
        out = _net_chain(pack[0], z, slope, kernel)
        for p in pack[1:]:  # N = 1 or 2 nets (never a loop over members)
            out = out.add_(_net_chain(p, z, slope, kernel))
        return out

    def _weights(self, device_type: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(w1, w2, w3) in the autocast dtype when autocast is on (cast once and kept, not on every product)."""
        if not torch.is_autocast_enabled(device_type):
            return self.w1, self.w2, self.w3
        dtype = torch.get_autocast_dtype(device_type)
        cached = self._cast.get(dtype)
        if cached is None or cached[0].device != self.w1.device:
            cached = self._cast[dtype] = (self.w1.to(dtype), self.w2.to(dtype), self.w3.to(dtype))
        return cached

    def _delta(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        w1, w2, w3 = self._weights(x.device.type)
        ones = torch.ones(x.shape[0], 1, device=x.device, dtype=w1.dtype)
        z = torch.cat([u.to(w1.dtype), x.to(w1.dtype), ones], -1)  # (B, 13): [u, x] (the nets' order), 1
        h1 = torch.mm(z, w1)  # (B, N·hp): every net's first layer in one product
        F.leaky_relu(h1, self.negative_slope, inplace=True)
        hp = self.hidden
        out: torch.Tensor | None = None
        for i in range(self.n_nets):  # N = 1 or 2 nets (never a loop over members)
            h2 = torch.mm(h1[:, i * hp : (i + 1) * hp], w2[i])  # (B, hp)
            F.leaky_relu(h2, self.negative_slope, inplace=True)
            # out of place: autocast (bfloat16) casts addmm's operands, not an in-place addmm_'s
            out = torch.mm(h2, w3[i]) if out is None else torch.addmm(out, h2, w3[i])
        assert out is not None
        return out

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.delta(x, u)

    @torch.no_grad()
    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Next state (B, 8) after dt; guarded like the model it was fused from."""
        nxt = self.delta(x, u).to(x.dtype).add_(x)
        if self.guards is not None:
            g = self.guards
            nxt[..., PRESSURES].clamp_(g.pressure_min, g.pressure_max)
            nxt[..., ANGLES].clamp_(-g.angle_limit, g.angle_limit)
        return nxt


def _net_chain(pack: tuple[torch.Tensor, ...], z: torch.Tensor, slope: float, kernel: str) -> torch.Tensor:
    """One net's Δx (B, 8) from z = [u, x, 1] (B, 13): act(z K1) → act(· K2) → · K3 through oneDNN, the activation
    fused into each product; with ``kernel == "mm"`` the hidden product goes through ``torch.mm`` (MKL) and its
    activation in place after it. With more than one thread, the skinny first and last products (13 in, 8 out)
    run on one and only the square hidden product on all (:mod:`core.parallel`): one parallel region, not
    three."""
    linear = torch.ops.mkldnn._linear_pointwise
    k1, k2, k3, w2 = pack
    serial = 1 if torch.get_num_threads() > 1 else None
    with intra_op_threads(serial):
        h = linear(z, k1, None, "leaky_relu", [slope], "")  # (B, hp)
    if kernel == "mm":
        h = F.leaky_relu(torch.mm(h, w2), slope, inplace=True)  # (B, hp)
    else:
        h = linear(h, k2, None, "leaky_relu", [slope], "")  # (B, hp)
    with intra_op_threads(serial):
        return linear(h, k3, None, "none", [], "")  # (B, 8)


#: the hidden product's kernels of the packed path: oneDNN (packed weight, fused activation) and torch.mm (MKL)
HIDDEN_KERNELS = ("onednn", "mm")
#: the kernel picked per (hidden width, nets, batch rows, threads), once per process (:func:`_pick_kernel`)
_KERNEL_CHOICE: dict[tuple[int, int, int, int], str] = {}


def _pick_kernel(candidates: dict[str, Any], rounds: int = 3, calls: int = 2) -> str:
    """The name of the fastest of ``candidates`` (name → a zero-argument call): each warmed once, then timed in
    ``rounds`` alternating blocks of ``calls`` calls; the fastest block of each is compared (the least disturbed
    by the machine's other load). Which one wins differs between CPUs and even VMs of one type (MKL's or
    oneDNN's blocking for this shape), never the result beyond float rounding (both are checked at packing)."""
    best = dict.fromkeys(candidates, float("inf"))
    for fn in candidates.values():
        fn()
    for _ in range(rounds):
        for name, fn in candidates.items():
            t0 = time.perf_counter()
            for _ in range(calls):
                fn()
            best[name] = min(best[name], time.perf_counter() - t0)
    return min(best, key=best.__getitem__)


_WORKER: tuple[int, ThreadPoolExecutor] | None = None
_WORKER_LOCK = threading.Lock()


def _net_worker() -> ThreadPoolExecutor:
    """The one thread (per process, made on first use) that runs the second net's chain beside the caller's. A
    forked child makes its own (the parent's thread does not exist there)."""
    global _WORKER
    with _WORKER_LOCK:
        if _WORKER is None or _WORKER[0] != os.getpid():
            _WORKER = (os.getpid(), ThreadPoolExecutor(1, thread_name_prefix="fused-net"))
        return _WORKER[1]


def _in_worker(threads: int, fn: Any, *args: Any) -> Any:
    """``fn(*args)`` with the worker thread's own intra-op threads set to ``threads`` (kept between calls)."""
    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)
    return fn(*args)


class SideBySideStep(nn.Module):
    """A combined :class:`~core.learning.networks.StepModel` of any two nets (e.g. the presets' PaperNets) for
    inference, with N_sim and N_err evaluated **side by side**: ``step(x: (B, 8), u: (B, 4) kPa) -> (B, 8)``.

    With two or more intra-op threads, N_sim runs on the process's one worker thread and N_err on the caller's,
    each on half the threads, joined once per step: two sequential chains of small products instead of one chain
    of parallel regions, each of which ends in a barrier that waits for a descheduled thread on a loaded machine.
    With one thread, under autocast (thread-local, the worker would not see it) or with a gradient wanted, it is
    the model's own ``step``. The arithmetic is the model's (x + (N_sim + N_err), then the guards): equal up to
    the products' float rounding at another thread count (tested).
    """

    def __init__(self, model: Any) -> None:
        super().__init__()
        if model.sim is None or model.err is None:
            raise ValueError("model: side by side needs N_sim and N_err")
        self.model = model
        self.dt = float(model.dt)
        self.guards = model.guards

    def _pair(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        threads = torch.get_num_threads()
        per_net = max(1, threads // 2)
        with intra_op_threads(per_net):
            first = _net_worker().submit(_in_worker, per_net, _no_grad_call, self.model.sim, x, u)
            try:
                second = self.model.err(x, u)
            finally:
                sim = first.result()
        return sim + second

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.model(x, u)

    @torch.no_grad()
    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Next state (B, 8) after dt; guarded like the model."""
        if torch.get_num_threads() < 2 or x.device.type != "cpu" or torch.is_autocast_enabled("cpu"):
            return self.model.step(x, u)
        nxt = x + self._pair(x, u)
        if self.guards.enabled:
            g = self.guards
            nxt[..., PRESSURES].clamp_(g.pressure_min, g.pressure_max)
            nxt[..., ANGLES].clamp_(-g.angle_limit, g.angle_limit)
        return nxt


def _no_grad_call(net: Any, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """``net(x, u)`` without autograd (grad mode is per thread: the worker's own is on)."""
    with torch.no_grad():
        return net(x, u)


def _first_layer(net: Any) -> torch.Tensor:
    w = net.linear[0].weight
    assert isinstance(w, torch.Tensor)
    return w


def fuse_for_inference(model: Any) -> Any:
    """The fused equivalent of ``model`` for inference, or ``None`` where fusion does not apply: the model's own
    ``fused_for_inference()`` (a :class:`~core.learning.dlmpc.DlmpcModel`, or a surrogate or combined
    :class:`~core.learning.networks.StepModel` of PublicNets with no state history), which calls
    :func:`fuse_nets`."""
    own = getattr(model, "fused_for_inference", None)
    return own() if callable(own) else None


def fuse_nets(nets: Sequence[Any], dt: float, guards: Any = None) -> FusedPublicStep | None:
    """The fused path over the paper's public nets (N_sim first, then N_err), or None where their shapes or
    activations differ. The caller checks that they are PublicNets in eval mode (dropout off)."""
    shapes = {tuple(_first_layer(n).shape) for n in nets}
    if len(shapes) != 1 or next(iter(shapes))[1] != N_STATE + N_INPUT:
        return None
    slopes = {float(getattr(n.act, "negative_slope", 0.01)) for n in nets}
    if len(slopes) != 1:
        return None
    return FusedPublicStep(list(nets), dt=float(dt), negative_slope=slopes.pop(), guards=guards)


# ---------------------------------------------------------------------------------------------------------------
# The presets' PaperNets: input context cached over the horizon


def _linears(seq: nn.Sequential) -> list[nn.Linear]:
    return [m for m in seq if isinstance(m, nn.Linear)]


def _paper_layers(net: Any) -> dict[str, Any]:
    """One PaperNet (history 1) folded for inference, in float64: ``x`` and ``u``: [(Wᵀ, b), …] of N_x and N_u
    (normalisation folded into the first), each followed by the activation; ``ox``, ``ou``, ``b``: N_out's first
    layer split over [o_x, o_u]; ``mid``: N_out's hidden layers after it; ``last``: its output layer scaled by σ_Δx
    (no activation)."""

    def chain(seq: nn.Sequential, mean: torch.Tensor, std: torch.Tensor) -> list[tuple[torch.Tensor, ...]]:
        out = [(lin.weight.detach().double(), lin.bias.detach().double()) for lin in _linears(seq)]
        w, b = out[0]
        wf = w / std.detach().double()  # z̃ = (z − m)/s  ⇒  W z̃ = (W/s) z − (W/s) m
        out[0] = (wf, b - wf @ mean.detach().double())
        return [(w.T, b) for w, b in out]

    outs = _linears(net.n_out)
    w1, b1 = outs[0].weight.detach().double(), outs[0].bias.detach().double()
    hx = net.cfg.x_hidden
    sigma = net.output_std.detach().double()
    wl, bl = outs[-1].weight.detach().double(), outs[-1].bias.detach().double()
    return {
        "x": chain(net.n_x, net.state_mean, net.state_std),
        "u": chain(net.n_u, net.action_mean, net.action_std),
        "ox": w1[:, :hx].T,
        "ou": w1[:, hx:].T,
        "b": b1,
        "mid": [(lin.weight.detach().double().T, lin.bias.detach().double()) for lin in outs[1:-1]],
        "last": ((wl * sigma[:, None]).T, bl * sigma),
    }


#: Below this many rows (a single state: the asynchronous loop's delay compensation) the products take the
#: portable path on the caller's thread: weights packed for a population's rows are re-laid out per call for
#: one row, and a thread hand-off costs more than a one-row product.
SMALL_BATCH_ROWS = 32


class FusedPaperStep(nn.Module):
    """N_sim (+ N_err) of the paper's architecture (:class:`~core.learning.networks.PaperNet`, history 1) for
    inference: ``step(x: (B, 8), u: (B, 4) kPa) -> (B, 8)``, and the same split in two for rollouts whose input
    is held over the horizon (``knots = 1``, the planners' default):

        ctx = input_context(u)           per net: o_u = N_u(u), then N_out's first layer's o_u part + its bias
        x'  = step_in_context(x, ctx)    per net: act(W_ox · N_x(x) + ctx) → the rest of N_out; summed, guarded

    ``input_context`` runs once per rollout and ``step_in_context`` once per horizon step: N_u and half of
    N_out's first layer are not recomputed T times (at the presets' widths a third of a step's products). A
    state shared by every row (the rollout's x0, expanded: stride 0) goes through N_x once. The normalisations
    are folded into the first layers and σ_Δx into the last. On the CPU in float32 (no autocast, no gradient)
    the products go through oneDNN with weights packed once and the activation fused where it is a LeakyReLU
    (checked once against the portable path; any failure turns it off), else ``F.linear``. With two nets and
    two or more threads the nets run side by side, one per thread (as :class:`FusedPublicStep`). Exact up to
    float rounding (tested against the model's ``step``).
    """

    def __init__(
        self, nets: Sequence[Any], *, dt: float, guards: Any | None = None, packed: bool | None = None
    ):
        super().__init__()
        if not nets:
            raise ValueError("nets: at least one network")
        ref = nets[0].n_out[0].weight
        acts = {(n.cfg.activation, float(n.cfg.negative_slope)) for n in nets}
        if len(acts) != 1:
            raise ValueError("nets: one activation for all")
        self.activation, self.negative_slope = acts.pop()
        self.dt = float(dt)
        self.guards = guards if guards is not None and getattr(guards, "enabled", False) else None
        self.packed = packed

        def cast(t: torch.Tensor) -> torch.Tensor:
            return t.to(ref.device, ref.dtype).contiguous()

        self.layers: list[dict[str, Any]] = []
        for net in nets:
            f = _paper_layers(net)
            self.layers.append(
                {
                    "x": [(cast(w), cast(b)) for w, b in f["x"]],
                    "u": [(cast(w), cast(b)) for w, b in f["u"]],
                    "ox": cast(f["ox"]),
                    "ou": cast(f["ou"]),
                    "b": cast(f["b"]),
                    "mid": [(cast(w), cast(b)) for w, b in f["mid"]],
                    "last": (cast(f["last"][0]), cast(f["last"][1])),
                }
            )
        self.n_nets = len(nets)
        #: per net the oneDNN-packed layers, made on first use; False: unavailable here
        self._pack: list[dict[str, Any]] | Literal[False] | None = None

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_pack"] = None  # packed (opaque) weights are made again on use
        return state

    # ------------------------------------------------------------------ the activation
    def _act(self, h: torch.Tensor) -> torch.Tensor:
        a = self.activation
        if a == "leaky_relu":
            return F.leaky_relu(h, self.negative_slope, inplace=True)
        if a == "relu":
            return F.relu(h, inplace=True)
        if a == "tanh":
            return h.tanh_()
        if a == "elu":
            return F.elu(h, inplace=True)
        return F.silu(h, inplace=True)

    # ------------------------------------------------------------------ the portable path (any device, autocast)
    def _lin(self, h: torch.Tensor, wb: tuple[torch.Tensor, torch.Tensor], act: bool) -> torch.Tensor:
        w, b = wb
        if torch.is_autocast_enabled(h.device.type):
            dt = torch.get_autocast_dtype(h.device.type)
            out = torch.addmm(b.to(dt), h.to(dt), w.to(dt))
        else:
            out = torch.addmm(b, h, w)
        return self._act(out) if act else out

    def _context_net(self, i: int, u: torch.Tensor, _: Any, pack: Any) -> torch.Tensor:
        if pack is not None:
            h = u
            for k in pack["u"]:
                h = self._plin(h, k, act=True)
            return self._plin(h, pack["ou"], act=False)
        L = self.layers[i]
        h = u.to(L["b"].dtype) if not torch.is_autocast_enabled(u.device.type) else u
        for wb in L["u"]:
            h = self._lin(h, wb, act=True)
        return self._lin(h, (L["ou"], L["b"]), act=False)

    def _delta_net(self, i: int, x: torch.Tensor, ctx: torch.Tensor, pack: Any) -> torch.Tensor:
        shared = x.dim() == 2 and x.shape[0] > 1 and x.stride(0) == 0  # one state for every row (x0 expanded)
        h = x[:1] if shared else x
        if pack is not None:
            if shared:  # one row: the portable products (packed weights are laid out for a population's rows)
                L = self.layers[i]
                for wb in L["x"]:
                    h = self._lin(h, wb, act=True)
                h = self._act(ctx + torch.mm(h, L["ox"]))
            else:
                for k in pack["x"]:
                    h = self._plin(h, k, act=True)
                h = self._act(self._plin(h, pack["ox"], act=False).add_(ctx))
            for k in pack["mid"]:
                h = self._plin(h, k, act=True)
            return self._plin(h, pack["last"], act=False)
        L = self.layers[i]
        if not torch.is_autocast_enabled(x.device.type):
            h = h.to(L["b"].dtype)
        for wb in L["x"]:
            h = self._lin(h, wb, act=True)
        w = L["ox"]
        if torch.is_autocast_enabled(h.device.type):
            w = w.to(torch.get_autocast_dtype(h.device.type))
            h = h.to(w.dtype)
        h = self._act(torch.mm(h, w) + ctx.to(h.dtype))
        for wb in L["mid"]:
            h = self._lin(h, wb, act=True)
        return self._lin(h, L["last"], act=False)

    # ------------------------------------------------------------------ the packed path (CPU, float32)
    def _plin(self, h: torch.Tensor, k: tuple[torch.Tensor, torch.Tensor | None], act: bool) -> torch.Tensor:
        w, b = k
        linear = torch.ops.mkldnn._linear_pointwise
        if act and self.activation == "leaky_relu":
            return linear(h, w, b, "leaky_relu", [self.negative_slope], "")
        out = linear(h, w, b, "none", [], "")
        return self._act(out) if act else out

    def _packed(self, x: torch.Tensor) -> list[dict[str, Any]] | None:
        if (
            self.packed is False
            or self._pack is False
            or x.device.type != "cpu"
            or x.shape[0] < SMALL_BATCH_ROWS
            or x.dtype != torch.float32
            or self.layers[0]["b"].dtype != torch.float32
            or torch.is_autocast_enabled("cpu")
            or (torch.is_grad_enabled() and x.requires_grad)
        ):
            return None
        if self._pack is None:
            self._pack = self._make_packed()
        return self._pack if isinstance(self._pack, list) else None

    def _make_packed(self) -> list[dict[str, Any]] | Literal[False]:
        if not torch.backends.mkldnn.is_available():
            return False
        try:
            rows = 1500  # the packing's batch hint: the paper's population
            reorder = torch.ops.mkldnn._reorder_linear_weight

            def pk(w: torch.Tensor, b: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
                return reorder(w.t().contiguous(), rows), b  # (out, in) for oneDNN

            pack = [
                {
                    "x": [pk(w, b) for w, b in L["x"]],
                    "u": [pk(w, b) for w, b in L["u"]],
                    "ox": pk(L["ox"], None),
                    "ou": pk(L["ou"], L["b"]),
                    "mid": [pk(w, b) for w, b in L["mid"]],
                    "last": pk(*L["last"]),
                }
                for L in self.layers
            ]

            def packed_delta(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
                parts = [
                    self._delta_net(i, x, self._context_net(i, u, None, p), p) for i, p in enumerate(pack)
                ]
                return torch.stack(parts).sum(0)

            def portable_delta(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
                parts = [
                    self._delta_net(i, x, self._context_net(i, u, None, None), None)
                    for i in range(self.n_nets)
                ]
                return torch.stack(parts).sum(0)

            if not _packed_agrees(packed_delta, portable_delta):
                return False
        except (RuntimeError, AttributeError, NotImplementedError):  # no oneDNN kernel for this build / CPU
            return False
        return pack

    # ------------------------------------------------------------------ the API
    def _each(self, fn: Any, a: torch.Tensor, per_net: list[torch.Tensor] | None) -> list[torch.Tensor]:
        """``fn(i, a, per_net[i], pack_i)`` for every net i; two nets on two or more threads side by side, one
        per thread (CPU, no autocast: autocast is thread-local and the worker would not see it)."""
        pack = self._packed(a)
        packs: list[Any] = list(pack) if pack is not None else [None] * self.n_nets
        extra: list[Any] = list(per_net) if per_net is not None else [None] * self.n_nets
        threads = torch.get_num_threads()
        if (
            self.n_nets == 2
            and threads >= 2
            and a.shape[0] >= SMALL_BATCH_ROWS
            and a.device.type == "cpu"
            and not torch.is_autocast_enabled("cpu")
        ):
            per = threads // 2
            with intra_op_threads(per):
                first = _net_worker().submit(_in_worker, per, _no_grad_apply, fn, 0, a, extra[0], packs[0])
                try:
                    second = fn(1, a, extra[1], packs[1])
                finally:
                    one = first.result()
            return [one, second]
        return [fn(i, a, extra[i], packs[i]) for i in range(self.n_nets)]

    @torch.no_grad()
    def input_context(self, u: torch.Tensor) -> list[torch.Tensor]:
        """Per net the part of its step that depends on the input only: (B, H_out) each, from u (B, 4) kPa."""
        return self._each(self._context_net, u, None)

    @torch.no_grad()
    def step_in_context(self, x: torch.Tensor, ctx: list[torch.Tensor]) -> torch.Tensor:
        """Next state (B, 8) after dt from x (B, 8) under the input whose :meth:`input_context` is ``ctx``."""
        parts = self._each(self._delta_net, x, ctx)
        delta = parts[0] if len(parts) == 1 else parts[0] + parts[1]
        nxt = delta.to(x.dtype) + x
        if self.guards is not None:
            g = self.guards
            nxt[..., PRESSURES].clamp_(g.pressure_min, g.pressure_max)
            nxt[..., ANGLES].clamp_(-g.angle_limit, g.angle_limit)
        return nxt

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.step(x, u) - x

    @torch.no_grad()
    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Next state (B, 8) after dt from x (B, 8) and u (B, 4) kPa; guarded like the model."""
        return self.step_in_context(x, self.input_context(u))


def _no_grad_apply(fn: Any, *args: Any) -> Any:
    """``fn(*args)`` without autograd (grad mode is per thread: the worker's own is on)."""
    with torch.no_grad():
        return fn(*args)
