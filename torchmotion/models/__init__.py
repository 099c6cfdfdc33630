"""Motion models: the linear-Gaussian TrajectoryModel base, PPCA, ProMP and the MotionDatabase."""

from torchmotion.models.base import TrajectoryModel, check_phase
from torchmotion.models.ppca import PPCA
from torchmotion.models.promp import ProMP

__all__ = ["PPCA", "ProMP", "TrajectoryModel", "check_phase"]
