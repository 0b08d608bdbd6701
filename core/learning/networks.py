"""The networks and the one-step models built from them.

A *net* maps ``(x: (..., 8), u: (..., 4))`` in raw units to a change of state ``dx: (..., 8)`` over 0.02 s; its
normalisation statistics are buffers inside it (state and input standardised, the output scaled by the std of Δx
and not shifted). A :class:`StepModel` combines a base (a surrogate net N_sim, or the batched analytical model)
with an optional error net N_err and the output guards, and is what the controller calls:
``step(x: (B, 8), u: (B, 4)) -> (B, 8)``.

State-history input (beyond the paper): a PaperNet with ``cfg.history`` = k > 1 also takes the k − 1 previous
states at the model's dt, ``past: (..., k−1, 8)`` **oldest first** (``past[..., -1, :]`` is x_{t−1}); its N_x
sees ``[x_{t−k+1}, …, x_{t−1}, x_t]``. ``past=None`` stands for a robot at rest: the current state repeated.
A StepModel's ``history`` is the largest k of its nets; each net gets the last k − 1 slots it needs.
:func:`shift_past` moves a state into the window; :func:`rollout` / :func:`rollout_step` do so along the rollout.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from core.learning.config import GuardConfig, NetConfig, PaperNetConfig, PublicNetConfig
from core.learning.dlmpc import PublicNet
from core.state import ANGLES, DT_MODEL, N_INPUT, N_STATE, PRESSURES


def _activation(cfg: PaperNetConfig) -> nn.Module:
    if cfg.activation == "leaky_relu":
        return nn.LeakyReLU(cfg.negative_slope)
    return {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "silu": nn.SiLU}[cfg.activation]()


def _mlp(
    n_in: int, hidden: int, layers: int, n_out: int, cfg: PaperNetConfig, act_out: bool
) -> nn.Sequential:
    mods: list[nn.Module] = []
    width = n_in
    for _ in range(layers):
        mods += [nn.Linear(width, hidden), _activation(cfg)]
        if cfg.dropout > 0:
            mods.append(nn.Dropout(cfg.dropout))
        width = hidden
    mods.append(nn.Linear(width, n_out))
    if act_out:
        mods.append(_activation(cfg))
    return nn.Sequential(*mods)


class PaperNet(nn.Module):
    """The paper's network (Figure 2): o_x = N_x(x̃), o_u = N_u(ũ), Δx = N_out([o_x, o_u]) · σ_Δx.

    forward(x: (..., 8) raw state, u: (..., 4) kPa) -> (..., 8) raw change of state over 0.02 s.
    """

    state_mean: torch.Tensor
    state_std: torch.Tensor
    action_mean: torch.Tensor
    action_std: torch.Tensor
    output_std: torch.Tensor

    def __init__(self, cfg: PaperNetConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.n_x = _mlp(N_STATE * cfg.history, cfg.x_hidden, cfg.x_layers, cfg.x_hidden, cfg, act_out=True)
        self.n_u = _mlp(N_INPUT, cfg.u_hidden, cfg.u_layers, cfg.u_hidden, cfg, act_out=True)
        self.n_out = _mlp(
            cfg.x_hidden + cfg.u_hidden, cfg.out_hidden, cfg.out_layers, N_STATE, cfg, act_out=False
        )
        for name, n in (("state", N_STATE), ("action", N_INPUT), ("output", N_STATE)):
            if name != "output":
                self.register_buffer(f"{name}_mean", torch.zeros(n))
            self.register_buffer(f"{name}_std", torch.ones(n))

    @property
    def history(self) -> int:
        """k: how many states (the current one and the k − 1 before it) N_x takes."""
        return self.cfg.history

    def forward(self, x: torch.Tensor, u: torch.Tensor, past: torch.Tensor | None = None) -> torch.Tensor:
        """x: (..., 8), u: (..., 4) kPa, past: (..., ≥ k−1, 8) previous states, oldest first (the last k − 1
        slots are used; None: x repeated); ignored when k = 1. Returns Δx (..., 8)."""
        k = self.cfg.history
        if k == 1:
            z = (x - self.state_mean) / self.state_std
        else:
            window = torch.cat([history_window(x, past, k), x.unsqueeze(-2)], -2)  # (..., k, 8)
            z = ((window - self.state_mean) / self.state_std).flatten(-2)
        ox = self.n_x(z)
        ou = self.n_u((u - self.action_mean) / self.action_std)
        return self.n_out(torch.cat([ox, ou], -1)) * self.output_std

    @property
    def last_layer(self) -> nn.Linear:
        layer = self.n_out[-1]
        assert isinstance(layer, nn.Linear)
        return layer


def history_window(x: torch.Tensor, past: torch.Tensor | None, k: int) -> torch.Tensor:
    """The k − 1 states before x that a history-k net takes, (..., k−1, 8) oldest first: the last k − 1 slots
    of ``past`` (..., m, 8), with its oldest slot repeated where m < k − 1; x repeated when ``past`` is None."""
    if past is None or past.shape[-2] == 0:
        return x.unsqueeze(-2).expand(*x.shape[:-1], k - 1, x.shape[-1])
    m = past.shape[-2]
    if m >= k - 1:
        return past[..., m - (k - 1) :, :]
    pad = past[..., :1, :].expand(*past.shape[:-2], k - 1 - m, past.shape[-1])
    return torch.cat([pad, past], -2)


def net_history(net: nn.Module | None) -> int:
    """k of a net (1 for a PublicNet, an analytical model or None)."""
    return net.history if isinstance(net, PaperNet) else 1


def shift_past(past: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """The window one step later: ``past`` (B, k−1, 8) without its oldest slot, then x (B, 8) as the newest."""
    return torch.cat([past[:, 1:], x.unsqueeze(1)], 1)


def build_net(cfg: NetConfig) -> nn.Module:
    """A fresh net for ``cfg`` (PaperNet or the public implementation's PublicNet)."""
    if isinstance(cfg, PaperNetConfig):
        return PaperNet(cfg)
    assert isinstance(cfg, PublicNetConfig)
    return PublicNet(hidden=cfg.hidden, dropout=cfg.dropout)


def last_layer(net: nn.Module) -> nn.Linear:
    """The output layer of a PaperNet or PublicNet (zero-initialised for N_err)."""
    layer = net.last_layer if isinstance(net, PaperNet) else getattr(net, "out", None)
    if not isinstance(layer, nn.Linear):
        raise TypeError(f"no output layer on {type(net).__name__}")
    return layer


def set_normalisation(net: nn.Module, stats: dict[str, np.ndarray]) -> None:
    """Write ``stats`` (state_mean/std (8,), action_mean/std (4,), output_std (8,)) into the net's buffers.

    A PublicNet's ``output_mean`` is set to 0: the change of state is scaled, never shifted.
    """
    for key, value in stats.items():
        buf = getattr(net, key)
        buf.copy_(torch.as_tensor(np.asarray(value), dtype=buf.dtype))
    if isinstance(net, PublicNet):
        net.output_mean.zero_()


def normalisation_of(net: nn.Module) -> dict[str, list[float]]:
    """The net's normalisation buffers as plain lists (for the bundle's metadata)."""
    keys = ("state_mean", "state_std", "action_mean", "action_std", "output_std")
    return {k: getattr(net, k).detach().cpu().double().tolist() for k in keys}


def guard_state(x: torch.Tensor, g: GuardConfig) -> torch.Tensor:
    """Project a state ``x: (..., 8)`` into the guard box (pressures in kPa, angles in rad)."""
    p = x[..., PRESSURES].clamp(g.pressure_min, g.pressure_max)
    q = x[..., ANGLES].clamp(-g.angle_limit, g.angle_limit)
    return torch.cat([p, x[..., 4:6], q], -1)


class StepModel(nn.Module):
    """A batched one-step model at ``dt`` = 0.02 s: x̂_{t+1} = guard(x_t + base(x_t, u_t) + N_err(x_t, u_t)).

    ``sim`` (a net, N_sim) or ``analytical`` (an object with ``.step(x, u)``, e.g.
    ``core.physics.model.AnalyticalStepModel``) is the base; ``err`` (a net, N_err) is optional. Kinds:
    ``surrogate`` (sim), ``combined`` (sim + err), ``hybrid`` (analytical + err), ``analytical``.
    When ``freeze_base``, the base's parameters take no gradient and it stays in eval mode (dropout off) even
    when the model is put in training mode, but gradients still flow *through* it to the states it is fed.

    forward(x: (B, 8), u: (B, 4)) -> dx (B, 8), differentiable; step(x, u) -> next state (B, 8), no grad.
    """

    dt: float = DT_MODEL

    def __init__(
        self,
        sim: nn.Module | None = None,
        err: nn.Module | None = None,
        *,
        analytical: Any | None = None,
        guards: GuardConfig | None = None,
        freeze_base: bool = False,
    ) -> None:
        super().__init__()
        if (sim is None) == (analytical is None):
            raise ValueError("StepModel: exactly one of sim and analytical is the base")
        self.sim = sim
        self.err = err
        # Not a submodule: its parameters are physics, not weights; it follows its inputs' device and dtype.
        object.__setattr__(self, "analytical", analytical)
        self.guards = guards or GuardConfig()
        self.freeze_base = freeze_base
        #: Set by load_bundle: {"path", "id", "kind"} and the bundle's whole metadata.
        self.bundle_info: dict[str, Any] = {}
        self.metadata: dict[str, Any] = {}
        if freeze_base and sim is not None:
            for p in sim.parameters():
                p.requires_grad_(False)
            sim.eval()

    @property
    def kind(self) -> str:
        if self.sim is not None:
            return "combined" if self.err is not None else "surrogate"
        return "hybrid" if self.err is not None else "analytical"

    def train(self, mode: bool = True) -> StepModel:
        super().train(mode)
        if self.freeze_base and self.sim is not None:
            self.sim.eval()
        return self

    @property
    def history(self) -> int:
        """k: the largest state-history input of its nets (1: the paper's models, the analytical base)."""
        return max(net_history(self.sim), net_history(self.err))

    def raw_delta(self, x: torch.Tensor, u: torch.Tensor, past: torch.Tensor | None = None) -> torch.Tensor:
        """Unguarded change of state (B, 8) over dt; ``past`` (B, k−1, 8) oldest first (see the module)."""
        if self.sim is not None:
            dx = self.sim(x, u, past) if net_history(self.sim) > 1 else self.sim(x, u)
        elif isinstance(self.analytical, nn.Module):
            dx = self.analytical(
                x, u
            )  # forward(x, u) -> dx, differentiable (AnalyticalStepModel, DlmpcModel)
        else:
            dx = self.analytical.step(x, u) - x  # type: ignore[attr-defined]
        if self.err is not None:
            dx = dx + (self.err(x, u, past) if net_history(self.err) > 1 else self.err(x, u))
        return dx

    def forward(self, x: torch.Tensor, u: torch.Tensor, past: torch.Tensor | None = None) -> torch.Tensor:
        dx = self.raw_delta(x, u, past)
        if self.guards.enabled:
            dx = guard_state(x + dx, self.guards) - x
        return dx

    @torch.no_grad()
    def step(self, x: torch.Tensor, u: torch.Tensor, past: torch.Tensor | None = None) -> torch.Tensor:
        """Next state (B, 8) after dt from x: (B, 8) and command u: (B, 4) kPa; ``past`` (B, k−1, 8) the
        previous states at dt, oldest first (None: x repeated; ignored when ``history`` is 1)."""
        nxt = x + self.raw_delta(x, u, past)
        if self.guards.enabled:  # in place on the fresh tensor: no extra allocation in the controller's loop
            g = self.guards
            nxt[..., PRESSURES].clamp_(g.pressure_min, g.pressure_max)
            nxt[..., ANGLES].clamp_(-g.angle_limit, g.angle_limit)
        return nxt

    def fused_for_inference(self) -> Any:
        """The inference path of this model in eval mode with no state history, the same result up to float
        rounding: PublicNets fused (:func:`core.learning.fused.fuse_nets`); the presets' PaperNets folded, with the
        input's part cached over a held input (:class:`core.learning.fused.FusedPaperStep`); any other combined
        pair side by side (:class:`core.learning.fused.SideBySideStep`); else None. Planners ask the model
        for it, so the planners know no network type."""
        from core.learning.fused import FusedPaperStep, SideBySideStep, fuse_nets

        if self.sim is None or int(getattr(self, "history", 1)) != 1:
            return None
        nets = [self.sim] + ([self.err] if self.err is not None else [])
        if any(n.training for n in nets):
            return None
        if all(isinstance(n, PublicNet) for n in nets):
            return fuse_nets(nets, self.dt, self.guards)
        papers = [n for n in nets if isinstance(n, PaperNet)]
        if len(papers) == len(nets) and len({(n.cfg.activation, n.cfg.negative_slope) for n in papers}) == 1:
            return FusedPaperStep(papers, dt=self.dt, guards=self.guards)
        if self.err is not None:  # any other pair (e.g. a PaperNet and a PublicNet): side by side
            return SideBySideStep(self)
        return None

    def with_guards(self, enabled: bool) -> StepModel:
        """The same networks (shared, not copied) with the guards switched on or off."""
        m = StepModel(
            self.sim,
            self.err,
            analytical=self.analytical,
            guards=self.guards.model_copy(update={"enabled": enabled}),
            freeze_base=self.freeze_base,
        )
        m.eval()
        return m

    @property
    def loss_scale(self) -> torch.Tensor:
        """σ_Δx (8,) that scales changes of state in the loss: the error net's when present, else the surrogate's."""
        net = self.err if self.err is not None else self.sim
        assert net is not None
        out_std = net.output_std
        assert isinstance(out_std, torch.Tensor)
        return out_std


def _history_of(model: Any) -> int:
    return int(getattr(model, "history", 1))


def rollout(
    model: nn.Module, x0: torch.Tensor, u: torch.Tensor, past0: torch.Tensor | None = None
) -> torch.Tensor:
    """Open-loop rollout (differentiable): x0 (B, 8), u (B, n, 4) -> predicted states x̂_1..x̂_n (B, n, 8).

    For a history-k model, ``past0`` (B, k−1, 8) holds the states before x0, oldest first (None: x0
    repeated); each predicted state is shifted into the window, as at inference.
    """
    xs = []
    x = x0
    k = _history_of(model)
    if k == 1:
        for i in range(u.shape[1]):
            x = x + model(x, u[:, i])
            xs.append(x)
        return torch.stack(xs, 1)
    past = history_window(x0, past0, k)
    for i in range(u.shape[1]):
        nxt = x + model(x, u[:, i], past)
        past = shift_past(past, x)
        x = nxt
        xs.append(x)
    return torch.stack(xs, 1)


@torch.no_grad()
def rollout_step(
    model: Any, x0: torch.Tensor, u: torch.Tensor, past0: torch.Tensor | None = None
) -> torch.Tensor:
    """Rollout with ``model.step`` (no grad): x0 (B, 8), u (B, n, 4) -> (B, n, 8); ``past0`` as in
    :func:`rollout` (used only by a model whose ``history`` > 1)."""
    xs = []
    x = x0
    k = _history_of(model)
    if k == 1:
        for i in range(u.shape[1]):
            x = model.step(x, u[:, i])
            xs.append(x)
        return torch.stack(xs, 1)
    past = history_window(x0, past0, k)
    for i in range(u.shape[1]):
        nxt = model.step(x, u[:, i], past)
        past = shift_past(past, x)
        x = nxt
        xs.append(x)
    return torch.stack(xs, 1)
