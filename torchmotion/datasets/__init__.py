"""Datasets: the embedded synthetic default (:func:`paper_like`), the shipped CMU subset and real-data adapters.

>>> from torchmotion.datasets import load, registry
>>> sorted(registry())[:2]
['cmu_mocap6', 'cmu_mocap6_10fps']
>>> load("paper_like").counts()["squat"]
94
"""

from torchmotion.datasets._paths import default_root
from torchmotion.datasets.cmu import SUBSET_CHANNELS, cmu_mocap6, cmu_mocap6_10fps
from torchmotion.datasets.opencap import opencap_expert1, opencap_label
from torchmotion.datasets.synthetic import PAPER_LIKE_JOINTS, PHASE_SPEED_VARIANCE, paper_like
from torchmotion.datasets.registry import DatasetInfo, info, load, registry

__all__ = [
    "DatasetInfo",
    "PAPER_LIKE_JOINTS",
    "PHASE_SPEED_VARIANCE",
    "SUBSET_CHANNELS",
    "cmu_mocap6",
    "cmu_mocap6_10fps",
    "default_root",
    "info",
    "load",
    "opencap_expert1",
    "opencap_label",
    "paper_like",
    "registry",
]
