"""The paper's published networks (``tsor13/DL-MPC`` state dicts), loaded without their training code.

Both files are single-path 12 → 505 → 505 → 8 networks (LeakyReLU 0.01; dropout 0.396 before the hidden
layer in training, off here) over raw units with normalisation vectors inside the state dict. See
``../shared/data/dlmpc/README.md``. They are data: load them from there, never copy them into the repository.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

DLMPC_DT = 0.02
SIM_FILE = "model_simulated.pth"
ERR_FILE = "model_error.pth"


class PublicNet(nn.Module):
    """The public implementation's one-step network: Δs = N(s, a) in raw units.

    forward(x: (..., 8) state, u: (..., 4) kPa) -> (..., 8) change of state over 0.02 s.
    """

    state_mean: torch.Tensor
    state_std: torch.Tensor
    action_mean: torch.Tensor
    action_std: torch.Tensor
    output_mean: torch.Tensor
    output_std: torch.Tensor

    def __init__(self, hidden: int = 505, dropout: float = 0.396) -> None:
        super().__init__()
        self.linear = nn.Sequential(nn.Linear(12, hidden))
        self.hidden = nn.Sequential(nn.Sequential(nn.Dropout(dropout), nn.Linear(hidden, hidden)))
        self.out = nn.Linear(hidden, 8)
        for name, n in (("state", 8), ("action", 4), ("output", 8)):
            self.register_buffer(f"{name}_mean", torch.zeros(n))
            self.register_buffer(f"{name}_std", torch.ones(n))
        self.act = nn.LeakyReLU(0.01)

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        z = torch.cat([(u - self.action_mean) / self.action_std, (x - self.state_mean) / self.state_std], -1)
        z = self.act(self.linear(z))
        z = self.act(self.hidden(z))
        return self.out(z) * self.output_std + self.output_mean


def load_public_net(
    path: str | Path, device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32
) -> PublicNet:
    """Load one published state dict into a :class:`PublicNet` in eval mode."""
    state = torch.load(Path(path), map_location="cpu", weights_only=True)
    hidden = int(state["linear.0.weight"].shape[0])
    net = PublicNet(hidden=hidden)
    net.load_state_dict({k: v.float() for k, v in state.items()})
    return net.to(device=device, dtype=dtype).eval()


class DlmpcModel(nn.Module):
    """The paper's surrogate, optionally plus its real-robot error network: a batched one-step model.

    step(x: (B, 8), u: (B, 4) kPa) -> (B, 8) next state after ``dt`` = 0.02 s.
    """

    dt = DLMPC_DT

    def __init__(self, sim: PublicNet, err: PublicNet | None = None) -> None:
        super().__init__()
        self.sim = sim
        self.err = err

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        dx = self.sim(x, u)
        if self.err is not None:
            dx = dx + self.err(x, u)
        return dx

    def fused_for_inference(self) -> Any:
        """The fused inference path of this model (:func:`core.learning.fused.fuse_nets`: the same result up to
        float rounding), or None where it does not apply (dropout on). Planners ask the model for it, so the
        planners know no network type."""
        from core.learning.fused import fuse_nets

        nets = [self.sim] + ([self.err] if self.err is not None else [])
        if any(n.training for n in nets):
            return None
        return fuse_nets(nets, self.dt)

    @torch.no_grad()
    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return x + self.forward(x, u)


def load_dlmpc(
    directory: str | Path,
    *,
    with_error: bool = True,
    device: str | torch.device = "cpu",
    dtype: torch.dtype = torch.float32,
) -> DlmpcModel:
    """The paper's N_sim (+ N_err when ``with_error``) from ``directory`` (holding the two .pth files)."""
    directory = Path(directory)
    for f in (SIM_FILE, ERR_FILE) if with_error else (SIM_FILE,):
        if not (directory / f).is_file():
            raise FileNotFoundError(f"dlmpc_dir: {directory / f} not found")
    sim = load_public_net(directory / SIM_FILE, device, dtype)
    err = load_public_net(directory / ERR_FILE, device, dtype) if with_error else None
    return DlmpcModel(sim, err).eval()
