"""Recordings and datasets: containers, readers (OpenSim .mot/.sto, Acclaim .amc, CMU block labels), resampling.

The containers (:class:`Recording`, :class:`Segment`, :class:`Demonstration`, :class:`MotionDataset`) hold torch
tensors; readers parse with plain Python/NumPy and report bad input as :class:`DataFormatError` naming file, line
and column. The datasets themselves (the embedded synthetic default and real-data adapters) are in
:mod:`torchmotion.datasets`.
"""

from torchmotion.data.acclaim import (
    CMU_ACTIONS,
    CMU_SKELETON,
    channel_names,
    labels_to_segments,
    read_amc,
    read_cmu_labels,
    read_skeleton_key,
)
from torchmotion.data.dataset import Fold, MotionDataset
from torchmotion.data.errors import DataFileNotFoundError, DataFormatError, TruncatedFileWarning, UnknownDatasetError
from torchmotion.data.opensim import read_mot, read_sto, write_mot
from torchmotion.data.recording import Demonstration, Recording, Segment
from torchmotion.data.resample import interpolate_linear, uniform_times

__all__ = [
    "CMU_ACTIONS",
    "CMU_SKELETON",
    "DataFileNotFoundError",
    "DataFormatError",
    "TruncatedFileWarning",
    "Demonstration",
    "Fold",
    "MotionDataset",
    "Recording",
    "Segment",
    "UnknownDatasetError",
    "channel_names",
    "interpolate_linear",
    "labels_to_segments",
    "read_amc",
    "read_cmu_labels",
    "read_mot",
    "read_skeleton_key",
    "read_sto",
    "uniform_times",
    "write_mot",
]
