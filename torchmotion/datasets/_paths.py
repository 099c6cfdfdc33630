"""Where real recordings are expected: ``$TORCHMOTION_DATA`` or ``../shared/data`` seen from the working folder."""

from __future__ import annotations

import os
from pathlib import Path

from torchmotion.data import DataFileNotFoundError

__all__ = ["default_root", "dataset_folder", "ENV_VAR"]

ENV_VAR = "TORCHMOTION_DATA"


def default_root() -> Path:
    """``$TORCHMOTION_DATA`` if set, else ``../shared/data`` relative to the current working folder."""
    env = os.environ.get(ENV_VAR)
    return Path(env) if env else Path.cwd().parent / "shared" / "data"


def dataset_folder(root: str | Path | None, folder: str, marker: str) -> Path:
    """Resolve a dataset's folder from a data root or the dataset folder itself.

    Args:
        root: the data root (holding ``folder``), the dataset folder itself, or None for :func:`default_root`.
        folder: the dataset's sub-folder name, e.g. ``"opencap-expert1"``.
        marker: a glob that must match inside the dataset folder (e.g. ``"*.mot"``).

    Raises:
        DataFileNotFoundError: naming every place looked at and the environment variable.
    """
    base = default_root() if root is None else Path(root)
    for candidate in (base / folder, base):
        if candidate.is_dir() and any(candidate.glob(marker)):
            return candidate
    raise DataFileNotFoundError(
        f"dataset folder {folder!r} not found: looked for {marker} in {base / folder} and {base} "
        f"(pass root=..., or set {ENV_VAR} to the folder that holds {folder}/)"
    )
