"""torchmotion.training: end-to-end tuning of the online pipeline's noise parameters with Lightning.

The only subpackage that imports Lightning, and only when one of its Lightning classes is first used
(``import torchmotion.training`` stays light):

- :class:`TuningSystem` (LightningModule) and :class:`FoldDataModule` (LightningDataModule);
- plain-PyTorch pieces: :class:`NoiseParameters`, :class:`NoiseValues`, :data:`HAND_SET`,
  :func:`run_episode` (the objective), :func:`fold_split`, :class:`PairDataset`, :func:`collate_pairs`,
  :func:`learn_database`, :func:`score_pairs`, :func:`read_checkpoint`, :func:`export_database`,
  :func:`load_tuned`, :func:`export_torchscript`, :func:`read_scalars`.

The tuning objective (:func:`run_episode`) is the online pipeline batched over (prefix, future) pairs from the
labelled onset, built from the same functional pieces as :class:`torchmotion.online.MotionPredictor`
(``iekf_phase_update``, ``condition``, the Woodbury log-density); the exported values drive that predictor.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "TuningSystem": "system",
    "CheckpointError": "checkpoint",
    "FoldDataModule": "datamodule",
    "NoiseParameters": "parameters",
    "NoiseValues": "parameters",
    "HAND_SET": "parameters",
    "run_episode": "objective",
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
