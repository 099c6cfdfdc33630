"""Lightning checkpoint IO that always loads with ``weights_only=True``, whatever the environment says.

``Trainer.fit/test(..., ckpt_path=...)`` (and so ``train/tune.py fit|test --ckpt_path``) reads checkpoints through
the strategy's ``CheckpointIO``, which passes ``weights_only=None`` to ``torch.load`` unless told otherwise: with
``TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD=1`` set, torch then unpickles arbitrary objects, so a crafted checkpoint runs
code. A tuning checkpoint holds plain tensors and built-in types only, so nothing is lost by always passing
``weights_only=True`` (an explicit argument wins over the variable). :class:`~torchmotion.training.TuningSystem`
installs :class:`WeightsOnlyCheckpointIO` in its trainer's strategy at ``setup``, which Lightning runs before it
restores a checkpoint.
"""

from __future__ import annotations

import pickle
from typing import Any

from lightning.fabric.plugins.io.checkpoint_io import CheckpointIO
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO

from torchmotion.training.checkpoint import CheckpointError

__all__ = ["WeightsOnlyCheckpointIO", "require_weights_only"]


class WeightsOnlyCheckpointIO(CheckpointIO):
    """Wraps another ``CheckpointIO`` (default ``TorchCheckpointIO``): saving is unchanged, loading is always
    ``weights_only=True`` and a refused or unreadable file raises :class:`CheckpointError` naming it."""

    def __init__(self, inner: CheckpointIO | None = None) -> None:
        self.inner = inner if inner is not None else TorchCheckpointIO()

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        self.inner.save_checkpoint(checkpoint, path, storage_options=storage_options)

    def load_checkpoint(self, path, map_location: Any | None = None, weights_only: bool | None = None) -> dict:
        # weights_only is ignored on purpose: a tuning checkpoint never needs arbitrary unpickling
        try:
            return self.inner.load_checkpoint(path, map_location=map_location, weights_only=True)
        except FileNotFoundError:
            raise
        except pickle.UnpicklingError as error:
            first = str(error).strip().splitlines()[0] if str(error).strip() else ""
            raise CheckpointError(f"{path}: refused: the checkpoint holds Python objects a tuning checkpoint never "
                                  f"contains (loaded with weights_only=True: {first})") from None
        except Exception as error:  # a truncated zip, random bytes
            first = str(error).strip().splitlines()[0] if str(error).strip() else ""
            raise CheckpointError(f"{path}: not a readable PyTorch checkpoint (truncated or corrupt?): "
                                  f"{type(error).__name__}: {first}") from None

    def remove_checkpoint(self, path) -> None:
        self.inner.remove_checkpoint(path)

    def teardown(self) -> None:
        self.inner.teardown()


def require_weights_only(trainer) -> None:
    """Make ``trainer`` load every checkpoint with ``weights_only=True`` (its own CheckpointIO kept for saving)."""
    strategy = getattr(trainer, "strategy", None)
    if strategy is None or isinstance(strategy.checkpoint_io, WeightsOnlyCheckpointIO):
        return
    strategy.checkpoint_io = WeightsOnlyCheckpointIO(strategy.checkpoint_io)
