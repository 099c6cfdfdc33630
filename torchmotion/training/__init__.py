"""torchmotion.training: end-to-end tuning of the online pipeline's noise parameters with Lightning.

The only subpackage that imports Lightning, and only when one of its Lightning classes is first used
(``import torchmotion.training`` stays light):

- :class:`TuningSystem` (LightningModule) and :class:`FoldDataModule` (LightningDataModule);
- plain-PyTorch pieces: :func:`run_episode` (the objective), :func:`episode_loss`, :func:`fold_split`, :class:`PairDataset`, :func:`collate_pairs`,
  :func:`learn_database`, :func:`score_pairs`, :func:`read_checkpoint`, :func:`export_database`,
  :func:`load_tuned`, :func:`export_torchscript`, :func:`read_scalars`.

The tuning objective (:func:`run_episode`) is a scan of :meth:`torchmotion.online.MotionPredictor.step` over
(prefix, future) pairs, scored with the predictor's own forecast; the tuned values are the predictor's parameters
(:class:`torchmotion.online.params.OnlineParameters`).
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "TuningSystem": "system",
    "CheckpointError": "checkpoint",
    "FoldDataModule": "datamodule",
    "run_episode": "objective",
    "episode_loss": "objective",
    "Episode": "objective",
    "fold_split": "pairs",
    "FoldSplit": "pairs",
    "PairDataset": "pairs",
    "collate_pairs": "pairs",
    "learn_database": "learn",
    "load_dataset": "learn",
    "score_pairs": "scoring",
    "read_scalars": "figures",
    "plot_scalars": "figures",
    "read_checkpoint": "checkpoint",
    "export_database": "export",
    "load_tuned": "export",
    "export_torchscript": "scripted",
    "scripted_step": "scripted",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"torchmotion.training.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'torchmotion.training' has no attribute {name!r}")
