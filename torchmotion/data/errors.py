"""Errors raised for bad recordings: always naming the file and, where it applies, the line and column."""

from __future__ import annotations

from pathlib import Path

__all__ = ["DataFormatError", "DataFileNotFoundError", "UnknownDatasetError", "where"]


class DataFormatError(ValueError):
    """A recording file (or an in-memory recording) does not hold what was expected.

    The message names the source (file path), the line (1-based, as an editor shows it) and the column
    where it applies, and says what was expected, e.g.
    ``squats1.mot, line 14, column 'hip_flexion_r': expected a number, found 'abc'``.
    """


class DataFileNotFoundError(DataFormatError, FileNotFoundError):
    """The recording file does not exist (both a :class:`DataFormatError` and a ``FileNotFoundError``)."""


class UnknownDatasetError(ValueError):
    """A dataset name that :func:`torchmotion.datasets.registry` does not know; the message lists the known ones."""


def where(source: str | Path | None, line: int | None = None, column: str | int | None = None) -> str:
    """Format ``file, line N, column 'c'`` for error messages (parts that are None are left out)."""
    parts = [str(source) if source is not None else "<in-memory recording>"]
    if line is not None:
        parts.append(f"line {line}")
    if column is not None:
        parts.append(f"column {column!r}" if isinstance(column, str) else f"column {column}")
    return ", ".join(parts)


def check_file(path: str | Path) -> Path:
    """Return ``path`` as a Path, or raise :class:`DataFileNotFoundError` naming it."""
    path = Path(path)
    if not path.exists():
        raise DataFileNotFoundError(f"{path}: no such file")
    if path.is_dir():
        raise DataFormatError(f"{path}: is a folder, expected a file")
    return path
