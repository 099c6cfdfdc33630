"""Subcommands of the ``torchmotion`` command, one module each (see :mod:`torchmotion.cli`).

Shared here: the checks of output paths, run before any work so that a bad ``--out`` fails in a second with
the user's own path in the message, not after the whole run with a temporary file's name.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["check_output_file", "check_output_folder"]


def _refuse(message: str):
    from torchmotion.cli import CLIError

    raise CLIError(message)


def check_output_file(value: str, flag: str = "--out") -> Path:
    """``value`` can be written as a file: not an existing folder, in an existing, writable folder."""
    path = Path(value)
    if path.is_dir():
        _refuse(f"{flag} {value}: is an existing folder; give a file path (e.g. {path / 'out'}{path.suffix})")
    parent = path.parent
    if not parent.exists():
        _refuse(f"{flag} {value}: the folder {str(parent)!r} does not exist (create it first)")
    if not parent.is_dir():
        _refuse(f"{flag} {value}: {str(parent)!r} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        _refuse(f"{flag} {value}: the folder {str(parent)!r} is not writable")
    return path


def check_output_folder(value: str, flag: str = "--out") -> Path:
    """``value`` can be used as an output folder: a folder, or creatable (its nearest existing ancestor is a
    writable folder)."""
    path = Path(value)
    if path.exists() and not path.is_dir():
        _refuse(f"{flag} {value}: is an existing file; give a folder")
    ancestor = path
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        _refuse(f"{flag} {value}: {str(ancestor)!r} is a file, so the folder cannot be created")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        _refuse(f"{flag} {value}: {str(ancestor)!r} is not writable")
    return path
