"""What every sampling planner shares: the config fields, and a base class over a batched one-step model.

The frame (planners.md, nempc.md): input sequences parameterised by ``K`` knots each (tensors (N, K, 4), kPa),
interpolated convexly onto the ``T`` model steps (:mod:`core.control.knots`); inputs clipped to
``[u_min, u_max]`` (inside 8–400 kPa) *before* the rollout, so the cost is always that of the inputs applied;
the cost of Eq. 7 plus the state-bound penalty (:func:`core.control.cost.trajectory_cost`, non-finite → +∞);
the warm start shifts a knot sequence forward by ``control_dt`` (interpolated; the tail holds the last knot).

:class:`SamplingPlanner` holds the model, the device, the seeded generator, the weights, the rollout (one batched
``model.step`` per horizon step, never a loop over members; state-history models included) and the public surface
the closed loop and the live view read: ``reset(x0)``, ``step(x_meas, x_goal) -> u``, ``last_plan``,
``last_cost``, ``n_finite``, ``elite_angles(k)``, ``generation_flops()``, ``rollouts_per_step()``. A planner
implements ``reset`` and ``step``; each step makes exactly one device-to-host copy (the 4 numbers applied).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch

from core.control.cost import trajectory_cost
from core.control.knots import interp_matrix, knot_positions
from core.parallel import intra_op_threads
from core.state import ANGLES, N_INPUT, N_STATE, PRESSURES, VELOCITIES

#: How many next-best members' predicted paths a step keeps for ``elite_angles`` (for the live view).
MAX_ELITE_PATHS = 8


class OneStepModel(Protocol):
    """Any batched one-step model: ``step(x: (B, 8), u: (B, 4)) -> (B, 8)`` after ``dt`` seconds."""

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor: ...


@dataclass(frozen=True)
class Plan:
    """The best member's predicted horizon at the last step.

    x: (T+1, 8) predicted states (x[0] = the measured state); u: (T, 4) inputs (kPa); cost: its cost;
    t: (T+1,) times ahead (s).
    """

    x: np.ndarray
    u: np.ndarray
    cost: float
    t: np.ndarray

    @property
    def angles(self) -> np.ndarray:
        """(T+1, 2) predicted (u, v) in rad."""
        return self.x[:, ANGLES]


def model_device(model: object) -> torch.device | None:
    """The device of the model's first parameter (None for a model without parameters)."""
    params = getattr(model, "parameters", None)
    if callable(params):
        for p in params():
            return p.device
    return None


class SamplingPlanner:
    """The shared part of every planner over a batched one-step model (see the module docstring).

    model: ``step(x, u)`` (surrogate, combined, analytical, hybrid, or a state-history model); config: the
    planner's config (the fields of :class:`~core.control.config.SamplingConfig`); device: where the samples live (default: the
    model's device, else cpu). Subclasses implement :meth:`reset` and :meth:`step` and
    :meth:`rollouts_per_step`.
    """

    config: Any

    def __init__(self, model: OneStepModel, config: Any, device: str | torch.device | None = None) -> None:
        self.model = model
        self.config = cfg = config
        #: What the rollouts call: the model's fused inference path where it offers one (``config.fuse``; the
        #: paper's network pairs, exact up to float rounding: ``model.fused_for_inference()``), else the model.
        self.rollout_model: OneStepModel = model
        fused = getattr(model, "fused_for_inference", None)
        if cfg.fuse and callable(fused):
            self.rollout_model = fused() or model
        model_dt = getattr(model, "dt", None)
        if model_dt is not None and abs(float(model_dt) - cfg.dt) > 1e-9:
            raise ValueError(f"dt: config {cfg.dt} s differs from the model's {model_dt} s")
        self.device = (
            torch.device(device) if device is not None else (model_device(model) or torch.device("cpu"))
        )
        #: The model arithmetic that runs ("float32" | "bfloat16"): ``precision="auto"`` resolved here once
        #: (:func:`core.control.precision.resolve_precision`); ``config`` then names it, so records say what ran.
        self.precision = _resolve_precision(cfg, self.rollout_model, self.device, self.rollouts_per_step)
        if cfg.precision != self.precision:
            self.config = cfg = cfg.model_copy(update={"precision": self.precision})
        #: k of a state-history model (1: the paper's models); its past measurements are every stride-th.
        self.history = int(getattr(model, "history", 1))
        self._hist_stride = max(1, round(cfg.dt / cfg.control_dt))
        if self.history > 1 and abs(self._hist_stride * cfg.control_dt - cfg.dt) > 1e-9:
            raise ValueError(
                f"control_dt: a state-history model needs dt ({cfg.dt} s) to be a whole multiple of it"
            )
        self._meas: torch.Tensor | None = None
        dev, f32 = self.device, torch.float32
        steps = torch.arange(cfg.horizon, dtype=torch.float64)
        #: (T, K) knots → inputs; (K, K) shift by one control period for the warm start.
        self.w_interp = interp_matrix(steps, cfg.knots, cfg.horizon).to(dev, f32)
        #: every horizon step applies the same input (one knot): a model's input-only part is computed once
        self._held_input = bool((self.w_interp == self.w_interp[:1]).all())
        shift = knot_positions(cfg.knots, cfg.horizon) + cfg.control_dt / cfg.dt
        self.w_shift = interp_matrix(shift, cfg.knots, cfg.horizon).to(dev, f32)
        self.q = torch.tensor(cfg.q, device=dev, dtype=f32)
        self.q_final = torch.tensor(cfg.q_final_diag, device=dev, dtype=f32)
        self.r = torch.tensor(cfg.r, device=dev, dtype=f32)
        inf = float("inf")
        lo = [-inf] * N_STATE
        hi = [inf] * N_STATE
        for i in range(VELOCITIES.start, VELOCITIES.stop):
            lo[i], hi[i] = -cfg.velocity_limit, cfg.velocity_limit
        for i in range(ANGLES.start, ANGLES.stop):
            lo[i], hi[i] = -cfg.angle_limit, cfg.angle_limit
        self.x_lo = torch.tensor(lo, device=dev, dtype=f32)
        self.x_hi = torch.tensor(hi, device=dev, dtype=f32)
        self.generator = torch.Generator(device=dev)
        self.u_prev = torch.empty(N_INPUT, device=dev, dtype=f32)
        self.generation = 0
        self._plan_x: torch.Tensor | None = None
        self._plan_u: torch.Tensor | None = None
        self._plan_cost: torch.Tensor | None = None
        self._last_costs: torch.Tensor | None = None
        self._elites_q: tuple[torch.Tensor, torch.Tensor] | None = None
        #: intra-op threads for the model's products while a step runs its bookkeeping serially (None: as set)
        self._model_threads: int | None = None

    # ------------------------------------------------------------------ to implement
    def reset(self, x0: np.ndarray | torch.Tensor | None = None) -> None:
        """Reseed, forget the plan; the 'last applied input' becomes x0's pressures (clipped)."""
        raise NotImplementedError

    def step(self, x_meas: np.ndarray | torch.Tensor, x_goal: np.ndarray | torch.Tensor) -> np.ndarray:
        """One planning step from the measured state x_meas (8,) toward x_goal ((8,) or (T, 8)); u (4,) kPa."""
        raise NotImplementedError

    def rollouts_per_step(self) -> int:
        """Sequences rolled out over the horizon per step (the compute budget; × T one-step evaluations)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ public API
    @property
    def n_finite(self) -> int:
        """How many sequences had a finite cost at the last step (the last batch evaluated)."""
        return 0 if self._last_costs is None else int(torch.isfinite(self._last_costs).sum())

    @property
    def last_cost(self) -> float:
        """The cost of the plan applied at the last step (nan before the first)."""
        return float("nan") if self._plan_cost is None else float(self._plan_cost)

    def elite_angles(self, k: int = 4) -> np.ndarray | None:
        """The predicted (u, v) paths (k, T+1, 2) of the k next-best sampled sequences at the last step, best
        first (None before the first step; at most :data:`MAX_ELITE_PATHS`). One small host copy, on request."""
        if self._elites_q is None:
            return None
        x, order = self._elites_q
        pick = order[1 : 1 + min(max(0, k), MAX_ELITE_PATHS)]
        return x[pick][:, :, ANGLES].float().cpu().numpy().astype(np.float64)

    @property
    def last_plan(self) -> Plan | None:
        """The applied plan's predicted horizon at the last step (None before the first step)."""
        if self._plan_x is None or self._plan_u is None or self._plan_cost is None:
            return None
        t = np.arange(self.config.horizon + 1) * self.config.dt
        return Plan(
            self._plan_x.float().cpu().numpy().astype(np.float64),
            self._plan_u.float().cpu().numpy().astype(np.float64),
            float(self._plan_cost),
            t,
        )

    @torch.no_grad()
    def predict_ahead(self, x: np.ndarray, u: np.ndarray, lead_s: float) -> np.ndarray | None:
        """The state (8,) ``lead_s`` s after ``x`` (8,) as the planner's model predicts it under ``u`` (n, 4) kPa,
        ``u[i]`` held over [i·dt, (i+1)·dt) (the last one past its end): whole model steps, then linear
        interpolation within the last one. The asynchronous loop's delay compensation (docs/realtime.md).
        None for a state-history model (its window of past measurements would mix predicted and measured states)."""
        if self.history > 1:
            return None
        dt = float(self.config.dt)
        steps = max(float(lead_s), 0.0) / dt
        whole = math.floor(steps + 1e-9)
        frac = steps - whole
        n = whole + (1 if frac > 1e-9 else 0)
        dev = self.device
        ua = torch.as_tensor(np.asarray(u, dtype=np.float32).reshape(-1, N_INPUT), device=dev)
        xs = [torch.as_tensor(np.asarray(x, dtype=np.float32).reshape(1, N_STATE), device=dev)]
        with intra_op_threads(1):  # one row: a parallel region per product would cost more than the product
            for i in range(n):  # a few model steps (never a loop over members)
                ui = ua[min(i, ua.shape[0] - 1)].reshape(1, N_INPUT)
                xs.append(self.rollout_model.step(xs[-1], ui).float())
        out = xs[whole] if n == whole else xs[whole] + frac * (xs[n] - xs[whole])
        return out.reshape(N_STATE).cpu().numpy().astype(np.float64)

    def generation_flops(self) -> float | None:
        """Model FLOP per step (:meth:`rollouts_per_step` × T one-step evaluations), counted by torch's FLOP
        counter; None if 0."""
        from torch.utils.flop_counter import FlopCounterMode

        n = self.rollouts_per_step()
        x = torch.zeros(n, N_STATE, device=self.device)
        u = torch.full((n, N_INPUT), 200.0, device=self.device)
        counter = FlopCounterMode(display=False)
        with counter, torch.no_grad():
            self.model.step(x, u)
        total = counter.get_total_flops()
        return float(total * self.config.horizon) if total else None

    #: Config fields a running planner takes in place, keeping its warm start (the cost and its bounds); a
    #: change of any other field builds a new planner (:func:`core.experiments.control.RunControl`).
    LIVE_FIELDS = frozenset(
        {"q", "q_final", "qf_scale", "r", "angle_limit", "velocity_limit", "bound_weight"}
    )

    def apply_settings(self, config: Any) -> bool:
        """Take ``config`` in place if it differs from the current one only in :attr:`LIVE_FIELDS` (same planner
        kind); return False (nothing changed) where a new planner is needed."""
        if type(config) is not type(self.config):
            return False
        if getattr(config, "precision", None) == "auto":  # "auto" was resolved when this planner was built
            config = config.model_copy(update={"precision": self.precision})
        old, new = self.config.model_dump(), config.model_dump()
        if any(old[k] != new[k] for k in old if k not in self.LIVE_FIELDS):
            return False
        dev, f32 = self.device, torch.float32
        self.config = config
        self.q = torch.tensor(config.q, device=dev, dtype=f32)
        self.q_final = torch.tensor(config.q_final_diag, device=dev, dtype=f32)
        self.r = torch.tensor(config.r, device=dev, dtype=f32)
        for i in range(VELOCITIES.start, VELOCITIES.stop):
            self.x_lo[i], self.x_hi[i] = -config.velocity_limit, config.velocity_limit
        for i in range(ANGLES.start, ANGLES.stop):
            self.x_lo[i], self.x_hi[i] = -config.angle_limit, config.angle_limit
        return True

    def swap_model(self, model: OneStepModel) -> None:
        """Roll out ``model`` from the next step on (same ``dt``), keeping the warm start (a hot swap)."""
        model_dt = getattr(model, "dt", None)
        if model_dt is not None and abs(float(model_dt) - self.config.dt) > 1e-9:
            raise ValueError(
                f"dt: the new model's {model_dt} s differs from the planner's {self.config.dt} s"
            )
        if int(getattr(model, "history", 1)) != self.history:
            raise ValueError("model: a hot swap keeps the state-history length")
        fused = getattr(model, "fused_for_inference", None)
        self.model = model
        self.rollout_model = (fused() or model) if self.config.fuse and callable(fused) else model

    def set_warm_start_shift(self, elapsed_s: float) -> None:
        """Make the warm start shift the knots by ``elapsed_s`` (s) instead of ``control_dt`` (the asynchronous
        planner: by the time that actually passed between two steps)."""
        cfg = self.config
        shift = knot_positions(cfg.knots, cfg.horizon) + max(float(elapsed_s), 0.0) / cfg.dt
        self.w_shift = interp_matrix(shift, cfg.knots, cfg.horizon).to(
            self.w_shift.device, self.w_shift.dtype
        )

    def shift(self, knots: torch.Tensor) -> torch.Tensor:
        """The warm start: knot sequences (N, K, 4) or (K, 4) shifted forward by ``control_dt``, the tail held."""
        if knots.ndim == 3:
            return torch.einsum("jk,nkc->njc", self.w_shift, knots)
        return torch.einsum("jk,kc->jc", self.w_shift, knots)

    # ------------------------------------------------------------------ shared internals
    def _reset_common(self, x0: np.ndarray | torch.Tensor | None) -> None:
        """Reseed the generator, set the last applied input from x0 (else u_min), forget plan and history."""
        cfg = self.config
        self.generator.manual_seed(cfg.seed)
        if x0 is not None:
            p = torch.as_tensor(np.asarray(x0, dtype=np.float32)[PRESSURES], device=self.device)
            self.u_prev = p.clamp(cfg.u_min, cfg.u_max)
        else:
            self.u_prev = torch.full((N_INPUT,), cfg.u_min, device=self.device)
        self.generation = 0
        self._plan_x = self._plan_u = self._plan_cost = None
        self._last_costs = None
        self._elites_q = None
        self._meas = None

    def _inputs(
        self, x_meas: np.ndarray | torch.Tensor, x_goal: np.ndarray | torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(x0 (8,), goal (T, 8)) on the device; the goal's shape is checked."""
        cfg = self.config
        dev = self.device
        x0 = torch.as_tensor(np.asarray(x_meas, dtype=np.float32), device=dev).reshape(N_STATE)
        goal = torch.as_tensor(np.asarray(x_goal, dtype=np.float32), device=dev)
        if goal.ndim == 1:
            goal = goal.reshape(1, N_STATE).expand(cfg.horizon, N_STATE)
        if goal.shape != (cfg.horizon, N_STATE):
            raise ValueError(f"x_goal: shape {tuple(goal.shape)}, expected (8,) or ({cfg.horizon}, 8)")
        return x0, goal

    def _evaluate(
        self, x0: torch.Tensor, goal: torch.Tensor, knots: torch.Tensor, past: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Roll knot sequences (N, K, 4) (already clipped) out from x0: (u_seq (N, T, 4), x (N, T+1, 8),
        cost (N,), +inf where not finite)."""
        u_seq = torch.einsum("tk,nkc->ntc", self.w_interp, knots)
        x = self._rollout(x0, u_seq, past)
        return u_seq, x, self._cost(x, u_seq, goal)

    def _cost(self, x: torch.Tensor, u_seq: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return trajectory_cost(
            x,
            u_seq,
            self.u_prev,
            goal,
            self.q,
            self.q_final,
            self.r,
            x_lo=self.x_lo,
            x_hi=self.x_hi,
            bound_weight=self.config.bound_weight,
        )

    def _clip(self, knots: torch.Tensor) -> torch.Tensor:
        return knots.clamp(self.config.u_min, self.config.u_max)

    def _past_or_none(self, x0: torch.Tensor) -> torch.Tensor | None:
        return self._past(x0) if self.history > 1 else None

    def _past(self, x0: torch.Tensor) -> torch.Tensor:
        """Push the measurement x0 (8,) into the buffer; the k − 1 measured states at t − j·dt (j = k−1 … 1),
        oldest first (k − 1, 8)."""
        m = (self.history - 1) * self._hist_stride + 1
        if self._meas is None:
            self._meas = x0.expand(m, N_STATE).clone()
        else:
            self._meas = torch.cat([self._meas[1:], x0[None]])
        return self._meas[: m - 1 : self._hist_stride]

    def _rollout(
        self, x0: torch.Tensor, u_seq: torch.Tensor, past: torch.Tensor | None = None
    ) -> torch.Tensor:
        """States (N, T+1, 8) from x0 under u_seq (N, T, 4); model arithmetic per ``precision``; ``past``
        (k−1, 8) the window of a state-history model, shared by every member and shifted along the rollout."""
        n, horizon, _ = u_seq.shape
        xs = [x0.expand(n, N_STATE)]
        use_bf16 = self.precision == "bfloat16"
        threads = self._model_threads  # the model's products on every thread (the rest may run serially)
        context = getattr(self.rollout_model, "input_context", None)
        with torch.autocast(device_type=self.device.type, dtype=torch.bfloat16, enabled=use_bf16):
            if past is None and self._held_input and callable(context):
                # the input is held over the horizon (one knot): the model's input-only part once per rollout
                with intra_op_threads(threads):
                    ctx = context(u_seq[:, 0])
                step_in = self.rollout_model.step_in_context  # type: ignore[attr-defined]
                for _ in range(horizon):
                    with intra_op_threads(threads):
                        nxt = step_in(xs[-1], ctx)
                    xs.append(nxt.float())
            elif past is None:
                for t in range(horizon):
                    with intra_op_threads(threads):
                        nxt = self.rollout_model.step(xs[-1], u_seq[:, t])
                    xs.append(nxt.float())
            else:
                window = past.expand(n, *past.shape)
                for t in range(horizon):
                    if t > 0:
                        window = torch.cat([window[:, 1:], xs[-2][:, None]], 1)
                    with intra_op_threads(threads):
                        nxt = self.model.step(xs[-1], u_seq[:, t], window)  # type: ignore[call-arg]
                    xs.append(nxt.float())
        return torch.stack(xs, dim=1)

    def _keep(
        self,
        x: torch.Tensor,
        u_seq: torch.Tensor,
        cost: torch.Tensor,
        order: torch.Tensor,
        best: torch.Tensor,
    ) -> None:
        """Remember the applied plan (member ``best``) and, lazily, the sampled paths for :meth:`elite_angles`."""
        self._plan_x, self._plan_u, self._plan_cost = x[best], u_seq[best], cost[best]
        self._elites_q = (x, order)  # gathered only when a live frame asks
        self._last_costs = cost

    def _apply(self, u_now: torch.Tensor) -> np.ndarray:
        """Book-keeping after a step; the one host copy per step."""
        self.u_prev = u_now
        self.generation += 1
        return u_now.cpu().numpy().astype(np.float64)


#: Up to this many numbers per batch tensor (P · (T+1) · 8), a CPU step runs everything but the model's
#: products on one thread: tensors that small do not pay for a parallel region (on a loaded machine each costs
#: a scheduling quantum while the other thread is descheduled), the products do.
SERIAL_BOOKKEEPING_MAX = 1 << 20


@contextmanager
def serial_bookkeeping(planner: SamplingPlanner, numbers: int) -> Iterator[None]:
    """Run a step's bookkeeping (sampling, cost, selection, breeding) on one CPU thread and the model's products
    on all of them, where the batch tensors hold at most :data:`SERIAL_BOOKKEEPING_MAX` numbers; else as is."""
    threads = torch.get_num_threads()
    off = not getattr(
        planner, "serial_bookkeeping", True
    )  # a planner may opt out (the bench's baseline does)
    if off or planner.device.type != "cpu" or threads <= 1 or numbers > SERIAL_BOOKKEEPING_MAX:
        yield
        return
    planner._model_threads = threads
    try:
        with intra_op_threads(1):
            yield
    finally:
        planner._model_threads = None


def _resolve_precision(cfg: Any, model: Any, device: torch.device, rows: Any) -> str:
    """``cfg.precision`` as it runs on ``device`` ("auto": probed on ``model`` at the planner's batch)."""
    from core.control.precision import resolve_precision, rollout_probe

    if cfg.precision != "auto":
        return str(cfg.precision)
    try:
        n = int(rows())
    except (NotImplementedError, AttributeError):  # a planner whose budget needs its own fields set first
        n = 256
    try:
        return resolve_precision("auto", device, rollout_probe(model, device, max(8, n)))
    except (TypeError, RuntimeError):  # a model the probe cannot step alone (state history): the safe choice
        return "float32"


def gaussian(
    generator: torch.Generator, shape: tuple[int, ...], device: torch.device, smoothing: float = 0.0
) -> torch.Tensor:
    """Standard normal noise of ``shape`` (N, K, 4); with ``smoothing`` α ∈ [0, 1) an AR(1) filter along the
    knots (axis 1), ε_k = α ε_{k−1} + √(1−α²) z_k, which keeps the unit variance of each knot."""
    z = torch.randn(shape, generator=generator, device=device)
    if smoothing <= 0 or shape[1] < 2:
        return z
    c = (1.0 - smoothing * smoothing) ** 0.5
    out = [z[:, 0]]
    for k in range(1, shape[1]):  # over knots (≤ horizon), never over members
        out.append(smoothing * out[-1] + c * z[:, k])
    return torch.stack(out, dim=1)


def colored_noise(
    generator: torch.Generator, shape: tuple[int, ...], device: torch.device, beta: float
) -> torch.Tensor:
    """Gaussian noise of ``shape`` (N, K, 4) with power spectrum ∝ 1/f^β along the knots (axis 1), each
    sequence scaled to unit variance per knot (iCEM's coloured noise; β = 0 is white). Shape (N, K, 4)."""
    n, k, c = shape
    if beta == 0 or k < 2:
        return torch.randn(shape, generator=generator, device=device)
    m = 2 * k  # drawn over twice the length and cropped: not forced periodic over the K knots
    f = torch.fft.rfftfreq(m, device=device)
    f[0] = f[1]  # the DC term gets the lowest frequency's amplitude (as the colorednoise package does)
    amp = f ** (-beta / 2.0)
    re = torch.randn(n, c, f.numel(), generator=generator, device=device)
    im = torch.randn(n, c, f.numel(), generator=generator, device=device)
    im[..., 0] = 0.0
    im[..., -1] = 0.0  # m is even: the Nyquist term is real
    mult = torch.full_like(amp, 4.0)  # Var x_j = (Σ_f w_f amp_f²) / m², w = 1 at DC and Nyquist, 4 between
    mult[0] = 1.0
    mult[-1] = 1.0
    sd = ((mult * amp * amp).sum() / (m * m)).sqrt()
    x = torch.fft.irfft(torch.complex(re * amp, im * amp), n=m, dim=-1)[..., :k] / sd  # (N, 4, K)
    return x.transpose(1, 2).contiguous()
