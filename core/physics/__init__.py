"""The first-principles model of the continuum joint (the paper's Eq. 1–4): parameters, kinematics, dynamics."""

from core.physics.model import AnalyticalStepModel, derivative, rk4_step
from core.physics.params import JointParams

__all__ = ["AnalyticalStepModel", "JointParams", "derivative", "rk4_step"]
