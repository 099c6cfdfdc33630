"""Datasets: the embedded synthetic default (:func:`paper_like`) and adapters for real recordings."""

from torchmotion.datasets.paper_like import PAPER_LIKE_JOINTS, PHASE_SPEED_VARIANCE, paper_like

__all__ = ["PAPER_LIKE_JOINTS", "PHASE_SPEED_VARIANCE", "paper_like"]
