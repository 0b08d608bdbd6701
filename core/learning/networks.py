"""The networks and the one-step models built from them.

A *net* maps ``(x: (..., 8), u: (..., 4))`` in raw units to a change of state ``dx: (..., 8)`` over 0.02 s; its
normalisation statistics are buffers inside it (state and input standardised, the output scaled by the std of Δx
and not shifted). A :class:`StepModel` combines a base (a surrogate net N_sim, or the batched analytical model)
with an optional error net N_err and the output guards, and is what the controller calls:
``step(x: (B, 8), u: (B, 4)) -> (B, 8)``.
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

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        ox = self.n_x((x - self.state_mean) / self.state_std)
        ou = self.n_u((u - self.action_mean) / self.action_std)
        return self.n_out(torch.cat([ox, ou], -1)) * self.output_std

    @property
    def last_layer(self) -> nn.Linear:
        layer = self.n_out[-1]
        assert isinstance(layer, nn.Linear)
        return layer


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

    def raw_delta(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Unguarded change of state (B, 8) over dt."""
        if self.sim is not None:
            dx = self.sim(x, u)
        elif isinstance(self.analytical, nn.Module):
            dx = self.analytical(
                x, u
            )  # forward(x, u) -> dx, differentiable (AnalyticalStepModel, DlmpcModel)
        else:
            dx = self.analytical.step(x, u) - x  # type: ignore[attr-defined]
        if self.err is not None:
            dx = dx + self.err(x, u)
        return dx

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        dx = self.raw_delta(x, u)
        if self.guards.enabled:
            dx = guard_state(x + dx, self.guards) - x
        return dx

    @torch.no_grad()
    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Next state (B, 8) after dt from x: (B, 8) and command u: (B, 4) kPa."""
        nxt = x + self.raw_delta(x, u)
        if self.guards.enabled:  # in place on the fresh tensor: no extra allocation in the controller's loop
            g = self.guards
            nxt[..., PRESSURES].clamp_(g.pressure_min, g.pressure_max)
            nxt[..., ANGLES].clamp_(-g.angle_limit, g.angle_limit)
        return nxt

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


def rollout(model: nn.Module, x0: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Open-loop rollout (differentiable): x0 (B, 8), u (B, n, 4) -> predicted states x̂_1..x̂_n (B, n, 8)."""
    xs = []
    x = x0
    for i in range(u.shape[1]):
        x = x + model(x, u[:, i])
        xs.append(x)
    return torch.stack(xs, 1)


@torch.no_grad()
def rollout_step(model: Any, x0: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Rollout with ``model.step`` (no grad): x0 (B, 8), u (B, n, 4) -> (B, n, 8)."""
    xs = []
    x = x0
    for i in range(u.shape[1]):
        x = model.step(x, u[:, i])
        xs.append(x)
    return torch.stack(xs, 1)
