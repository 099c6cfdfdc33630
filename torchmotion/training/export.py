"""Export a tuning checkpoint: a portable database file with the tuned values, or a TorchScript streaming step.

The database file is :meth:`MotionDatabase.to_dict` plus one key, ``"online"``: the tuned
:class:`~torchmotion.online.OnlineConfig` (the settings the tuning ran with, the noise parameters at their tuned
values). The tuned values are the predictor's own parameters, so nothing is translated: ``MotionPredictor(database,
OnlineConfig(**online))`` is the predictor that was tuned. :func:`load_tuned` returns both. Nothing here imports
Lightning.
"""

from __future__ import annotations

import os
from pathlib import Path

from torchmotion.models.database import read_database_file, write_database_file
from torchmotion.training.checkpoint import CheckpointError, read_checkpoint

__all__ = ["export_database", "load_tuned"]

ONLINE_KEY = "online"


def export_database(checkpoint_path: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Write the portable database file of a tuning checkpoint (atomically); returns its path."""
    checkpoint = read_checkpoint(checkpoint_path)
    raw = checkpoint.database().to_dict()
    raw[ONLINE_KEY] = dict(checkpoint.online)
    raw["tuned_from"] = {"checkpoint": str(checkpoint.path), "global_step": checkpoint.global_step}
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
