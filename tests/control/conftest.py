"""A small, exactly known batched model for controller tests."""

from __future__ import annotations

import pytest
import torch


class ToyJoint:
    """Pressures follow the command within a step; angles relax halfway to gain·(p1 − p2, p3 − p4) per step.

    step(x: (B, 8), u: (B, 4)) -> (B, 8), dt = 0.02 s. Equilibrium of (u, v) = gain · (u1 − u2, u3 − u4).
    """

    dt = 0.02

    def __init__(self, gain: float = 0.004) -> None:
        self.gain = gain
        self.calls = 0

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        self.calls += 1
        q = x[:, 6:8]
        target = self.gain * torch.stack([u[:, 0] - u[:, 1], u[:, 2] - u[:, 3]], -1)
        q_next = q + 0.5 * (target - q)
        return torch.cat([u, (q_next - q) / self.dt, q_next], -1)


@pytest.fixture
def toy() -> ToyJoint:
    return ToyJoint()
