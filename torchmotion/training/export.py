"""Export a tuning checkpoint: a portable database file with the tuned values, or a TorchScript streaming step.

The database file is :meth:`MotionDatabase.to_dict` plus one key, ``"online"``: the tuned values under
:class:`~torchmotion.online.OnlineConfig` field names (``process_noise``, ``initial_variance``, ``noise_scale``,
``conditioning_noise``, ``gamma``). The observation-noise scale is folded into every model's own ``noise_scale``
buffer, so ``MotionDatabase.load`` alone already gives the tuned models; :func:`load_tuned` also returns the
``OnlineConfig``. Nothing here imports Lightning.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from torchmotion.models.database import read_database_file, write_database_file
from torchmotion.training.checkpoint import CheckpointError, TunedCheckpoint, read_checkpoint
from torchmotion.training.parameters import NoiseValues

__all__ = ["online_values", "tuned_database", "export_database", "load_tuned"]

ONLINE_KEY = "online"


def online_values(noise: NoiseValues, stride: int = 1) -> dict[str, float]:
    """Tuned values under OnlineConfig field names.

    ``stride``: the tuning ran the filter on every ``stride``-th sample, so its ``Q`` (variance per kept step)
    is ``stride`` times the per-sample variance of a random walk: the predictor, which runs every sample, gets
    ``Q / stride``.
    """
    return {
        "process_noise": noise.q / stride,
        "initial_variance": noise.p0,
        "noise_scale": noise.r_scale,  # R = noise_scale * sigma_avg^2 (MotionPredictor)
        "conditioning_noise": noise.rho_cond**2,
        "gamma": noise.gamma,
    }


def tuned_database(checkpoint: TunedCheckpoint):
    """The checkpoint's database with the tuned observation-noise scale folded into its models."""
    database = checkpoint.database()
    with torch.no_grad():
        for model in database.models:
            model.noise_scale = model.noise_scale * checkpoint.noise.obs_noise_scale
    return database


def export_database(checkpoint_path: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Write the portable database file of a tuning checkpoint (atomically); returns its path."""
    checkpoint = read_checkpoint(checkpoint_path)
    database = tuned_database(checkpoint)
    stride = int(checkpoint.hyper_parameters.get("stride", 1) or 1)
    raw = database.to_dict()
    raw[ONLINE_KEY] = online_values(checkpoint.noise, stride)
    raw["tuned_from"] = {"checkpoint": str(checkpoint.path), "global_step": checkpoint.global_step,
                         "noise": checkpoint.noise.to_dict(), "stride": stride}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    return write_database_file(raw, out)  # checksummed over the tuned values too


def load_tuned(path: str | os.PathLike):
    """``(MotionDatabase, OnlineConfig)`` from an exported file (a plain database file gives the defaults)."""
    from torchmotion.models import MotionDatabase
    from torchmotion.online import OnlineConfig

    raw = read_database_file(path)  # verified once (checksum included), then built from the same dict
    database = MotionDatabase.from_dict(raw, source=str(path))
    online = raw.get(ONLINE_KEY) or {}
    try:
        return database, OnlineConfig(**online)
    except (TypeError, ValueError) as error:
        raise CheckpointError(f"{path}: bad '{ONLINE_KEY}' entry {online}: {error}") from None
