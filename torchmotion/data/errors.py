"""Errors raised for bad recordings: always naming the file and, where it applies, the line and column."""

from __future__ import annotations

import warnings
from pathlib import Path

__all__ = ["DataFormatError", "DataFileNotFoundError", "UnknownDatasetError", "TruncatedFileWarning", "where"]


class DataFormatError(ValueError):
    """A recording file (or an in-memory recording) does not hold what was expected.

    The message names the source (file path), the line (1-based, as an editor shows it) and the column
    where it applies, and says what was expected, e.g.
    ``squats1.mot, line 14, column 'hip_flexion_r': expected a number, found 'abc'``.
    """


class DataFileNotFoundError(DataFormatError, FileNotFoundError):
    """The recording file does not exist (both a :class:`DataFormatError` and a ``FileNotFoundError``)."""


class TruncatedFileWarning(UserWarning):
    """A text recording that does not end with a line end: its last value may have been cut short."""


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


def warn_if_truncated(path: str | Path, text: str, n_lines: int) -> None:
    """Warn (:class:`TruncatedFileWarning`) when ``text``, a whole file, does not end with a line end.

    Every writer of these formats ends its last line; a file cut inside its last number still parses (``12.5``
    cut to ``12.``), so a missing final line end is the one sign of it that the format leaves.
    """
    if text and not text.endswith(("\n", "\r")):
        warnings.warn(TruncatedFileWarning(
            f"{where(path, n_lines)}: the file does not end with a line end, so it may be truncated: the last value "
            "read may have been cut short (check the file, e.g. against its source)"), stacklevel=3)


def check_ascii_numbers(text: str, path: str | Path, line: int, columns=None) -> None:
    """Refuse a line of numbers holding a non-ASCII character: Python and NumPy read other scripts' digits
    (``'١٢'`` is 12) and a stray ``'²'`` would otherwise surface as a bare ``ValueError``."""
    if text.isascii():
        return
    for k, token in enumerate(text.split()):
        if not token.isascii():
            bad = next(ch for ch in token if not ch.isascii())
            column = columns[k] if columns is not None and k < len(columns) else None
            raise DataFormatError(f"{where(path, line, column)}: expected a number in ASCII digits, found {token!r} "
                                  f"(character {bad!r}, U+{ord(bad):04X})")
    bad = next(ch for ch in text if not ch.isascii())  # a non-ASCII space between the numbers
    raise DataFormatError(f"{where(path, line)}: non-ASCII character {bad!r} (U+{ord(bad):04X}) in a line of numbers")
