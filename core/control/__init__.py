"""NEMPC: non-linear evolutionary model predictive control over any batched one-step model (the paper, section 3.1).

Public surface: :class:`NEMPCConfig`, :class:`NEMPC`, :class:`Plan`, :func:`interp_matrix`, :func:`trajectory_cost`.
"""

from core.control.config import NEMPCConfig
from core.control.cost import trajectory_cost
from core.control.knots import interp_matrix, knot_positions
from core.control.nempc import NEMPC, Plan

__all__ = ["NEMPC", "NEMPCConfig", "Plan", "interp_matrix", "knot_positions", "trajectory_cost"]
