"""Motion models: the linear-Gaussian TrajectoryModel base, PPCA, ProMP and the MotionDatabase.

>>> from torchmotion.models import MotionDatabase, PPCA, ProMP
"""

from torchmotion.models.base import TrajectoryModel, check_phase
from torchmotion.models.database import FORMAT_VERSION, MODELS, DatabaseFormatError, MotionDatabase
from torchmotion.models.ppca import PPCA
from torchmotion.models.promp import ProMP
from torchmotion.models.stacked import StackedModels

__all__ = [
    "FORMAT_VERSION",
    "MODELS",
    "DatabaseFormatError",
    "MotionDatabase",
    "PPCA",
    "ProMP",
    "StackedModels",
    "TrajectoryModel",
    "check_phase",
]
