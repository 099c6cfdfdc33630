"""Reading tuning checkpoints without Lightning: validation with clear errors, and the tuned values they hold.

A Lightning checkpoint of :class:`~torchmotion.training.system.TuningSystem` is a ``torch.save`` dict with
``state_dict`` (the predictor's raw parameters ``predictor.params.raw_<name>`` and its tables), ``hyper_parameters``,
``global_step`` and the ``torchmotion`` entry (format version, the database's portable file as bytes, the model
names, the tuned OnlineConfig: the parameters' current values under its field names).
Everything in it is plain tensors and built-in types, so it loads with ``weights_only=True``.
"""

from __future__ import annotations

import math
import os
import pickle
import tempfile
from dataclasses import dataclass
from pathlib import Path

import torch

from torchmotion.online.params import PARAMETER_NAMES

__all__ = ["CheckpointError", "TunedCheckpoint", "read_checkpoint", "CHECKPOINT_KEY", "CHECKPOINT_FORMAT",
           "database_to_tensor", "database_from_tensor"]

CHECKPOINT_KEY = "torchmotion"
CHECKPOINT_FORMAT = 2  # 2: the predictor's own parameters and the tuned OnlineConfig


class CheckpointError(ValueError):
    """A checkpoint that is not a torchmotion tuning checkpoint, is damaged, or does not match its database."""


def _database_class():
    from torchmotion.models import MotionDatabase

    return MotionDatabase


def database_to_tensor(database) -> torch.Tensor:
    """The database's portable file as a uint8 tensor (safe for ``torch.load(weights_only=True)``)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "database.pt")
        database.save(path)
        with open(path, "rb") as f:
            data = f.read()
    return torch.frombuffer(bytearray(data), dtype=torch.uint8).clone()


def database_from_tensor(data: torch.Tensor, loader=None, checkpoint: str = "the checkpoint"):
    """Inverse of :func:`database_to_tensor` (``loader`` defaults to ``MotionDatabase.load``).

    Raises:
        CheckpointError: naming ``checkpoint`` (never the temporary file the loader read) when the bytes are not
        a readable database.
    """
    loader = loader or _database_class().load
    if not isinstance(data, torch.Tensor) or data.dtype != torch.uint8 or data.dim() != 1:
        raise CheckpointError(f"{checkpoint}: the embedded database must be a 1-D uint8 tensor, got "
                              f"{type(data).__name__} {getattr(data, 'dtype', '')}")
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "database.pt")
        with open(path, "wb") as f:
            f.write(bytes(data.numpy().tobytes()))
        try:
            return loader(path)
        except Exception as error:
            text = str(error)
            if text.startswith(path):  # loaders name their file first: that name means nothing to the user
                text = text[len(path):].lstrip(": ")
            text = text.replace(path, "the embedded database")
            raise CheckpointError(f"{checkpoint}: the embedded database cannot be read: {text}") from None


@dataclass
class TunedCheckpoint:
    """What a tuning checkpoint holds, read without Lightning."""

    path: Path
    online: dict  # the tuned OnlineConfig fields (process_noise per sample)
    database_bytes: torch.Tensor  # (n,) uint8, the database's portable file
    names: list[str]
    hyper_parameters: dict
    global_step: int

    def database(self, loader=None):
        """The embedded database (``loader`` defaults to ``MotionDatabase.load``)."""
        return database_from_tensor(self.database_bytes, loader, str(self.path))


def read_checkpoint(path: str | os.PathLike) -> TunedCheckpoint:
    """Load and check a tuning checkpoint; every failure is a :class:`CheckpointError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    with open(path, "rb") as handle:
        magic = handle.read(4)
    if magic != b"PK\x03\x04":  # torch.save writes a zip archive; anything else is not one of ours
        raise CheckpointError(f"{path}: not a readable PyTorch checkpoint (not a PyTorch zip archive: starts with "
                              f"{magic!r})")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:  # what weights_only raises on objects other than tensors and builtins
        first = str(error).strip().splitlines()[0] if str(error).strip() else ""
        raise CheckpointError(f"{path}: refused: the checkpoint holds Python objects a tuning checkpoint never "
                              f"contains (loaded with weights_only=True: {first})") from None
    except Exception as error:  # truncated zip, random bytes
        raise CheckpointError(f"{path}: not a readable PyTorch checkpoint (truncated or corrupt?): "
                              f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}") from None
    if not isinstance(raw, dict):
        raise CheckpointError(f"{path}: expected a checkpoint dict, got {type(raw).__name__}")
    payload = raw.get(CHECKPOINT_KEY)
    if not isinstance(payload, dict):
        hint = " (a database file? export takes the Lightning checkpoint of a tuning run)" if "models" in raw else ""
        raise CheckpointError(f"{path}: not a torchmotion tuning checkpoint: no '{CHECKPOINT_KEY}' entry{hint}; "
                              f"keys: {sorted(map(str, raw))}")
    if payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: tuning checkpoint format {payload.get('format')!r}; this torchmotion reads "
                              f"format {CHECKPOINT_FORMAT}")
    state = raw.get("state_dict")
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: no state_dict")
    for name in PARAMETER_NAMES:
        key = f"predictor.params.raw_{name}"
        if key not in state:
            raise CheckpointError(f"{path}: state_dict lacks {key!r} (a checkpoint of another module?); "
                                  f"has {sorted(state)[:12]}")
        if not math.isfinite(float(state[key])):
            raise CheckpointError(f"{path}: tuned raw {name} = {float(state[key])} is not finite")
    online = payload.get("online")
    if not isinstance(online, dict):
        raise CheckpointError(f"{path}: the '{CHECKPOINT_KEY}' entry holds no tuned 'online' settings")
    from torchmotion.online import OnlineConfig

    try:
        OnlineConfig(**online)
    except (TypeError, ValueError) as error:
        raise CheckpointError(f"{path}: bad tuned 'online' settings: {error}") from None
    data = payload.get("database")
    if not isinstance(data, torch.Tensor) or data.dtype != torch.uint8 or data.dim() != 1 or data.numel() == 0:
        raise CheckpointError(f"{path}: the embedded database is missing or not a byte tensor")
    return TunedCheckpoint(path=path, online=dict(online), database_bytes=data,
                           names=list(payload.get("names", [])), hyper_parameters=dict(raw.get("hyper_parameters", {})),
                           global_step=int(raw.get("global_step", 0)))
