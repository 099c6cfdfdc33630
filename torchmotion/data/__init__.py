"""Recordings and datasets: containers, readers (OpenSim .mot/.sto, Acclaim .amc, CMU block labels), resampling.

The containers (:class:`Recording`, :class:`Segment`, :class:`Demonstration`, :class:`MotionDataset`) hold torch
tensors; readers parse with plain Python/NumPy and report bad input as :class:`DataFormatError` naming file, line
and column. The datasets themselves (the embedded synthetic default and real-data adapters) are in
:mod:`torchmotion.datasets`.
"""

from torchmotion.data.dataset import Fold, MotionDataset
from torchmotion.data.errors import DataFileNotFoundError, DataFormatError, UnknownDatasetError
from torchmotion.data.recording import Demonstration, Recording, Segment
from torchmotion.data.resample import interpolate_linear, uniform_times

__all__ = [
    "DataFileNotFoundError",
    "DataFormatError",
    "Demonstration",
    "Fold",
    "MotionDataset",
    "Recording",
    "Segment",
    "UnknownDatasetError",
    "interpolate_linear",
    "uniform_times",
]
