"""State and input conventions shared by every part of softmpc.

State ``x`` (8,): ``[p1, p2, p3, p4, du, dv, u, v]`` in ``[kPa x4, rad/s x2, rad x2]`` (the paper's [p, q̇, q],
q = (θ, φ) = (u, v)). Input ``u`` (4,): the commanded pressures ``p_ref1..p_ref4`` in kPa.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

STATE_NAMES: tuple[str, ...] = ("p1", "p2", "p3", "p4", "du", "dv", "u", "v")
STATE_UNITS: tuple[str, ...] = ("kPa", "kPa", "kPa", "kPa", "rad/s", "rad/s", "rad", "rad")
INPUT_NAMES: tuple[str, ...] = ("p_ref1", "p_ref2", "p_ref3", "p_ref4")
INPUT_UNITS: tuple[str, ...] = ("kPa",) * 4
N_STATE = 8
N_INPUT = 4
#: Index slices into the state vector.
PRESSURES = slice(0, 4)
VELOCITIES = slice(4, 6)
ANGLES = slice(6, 8)

#: The safe command range (kPa, gauge). Every plant boundary clamps to it.
P_MIN = 8.0
P_MAX = 400.0
#: Joint limits of the real robot (rad, per axis).
Q_LIMIT = float(np.pi / 2)
#: Default simulation step (s) and learned-model / controller step (s).
DT_SIM = 1e-3
DT_MODEL = 0.02

A = TypeVar("A", np.ndarray, torch.Tensor)


def clamp_pressure(u: A) -> A:
    """Clamp commanded pressures (kPa) to the safe range [P_MIN, P_MAX]; NaN becomes P_MIN.

    Works on numpy arrays and torch tensors of any shape.
    """
    if isinstance(u, torch.Tensor):
        return torch.nan_to_num(u, nan=P_MIN).clamp(P_MIN, P_MAX)
    return np.clip(np.nan_to_num(np.asarray(u, dtype=float), nan=P_MIN), P_MIN, P_MAX)


def default_x0() -> np.ndarray:
    """The default initial state: pressures 8 kPa, at rest, straight. Shape (8,)."""
    x = np.zeros(N_STATE)
    x[PRESSURES] = P_MIN
    return x
