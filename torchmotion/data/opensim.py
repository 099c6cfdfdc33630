"""OpenSim storage files (``.mot`` / ``.sto``): reader and atomic writer.

The format: a header of ``key=value`` lines (``nRows``, ``nColumns``, ``inDegrees``, ...) ended by a line
``endheader``, then a line of column labels (first ``time``), then one whitespace-separated row per sample.
This is what OpenSim inverse kinematics writes, and what the original study's joint angles came in.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from torchmotion._atomic import atomic_open
from torchmotion.data.errors import DataFormatError, check_ascii_numbers, check_file, warn_if_truncated, where
from torchmotion.data.recording import Recording

__all__ = ["read_mot", "read_sto", "write_mot"]

_TRANSLATION_SUFFIXES = ("_tx", "_ty", "_tz")


def _parse_header(lines: list[str], path: Path) -> tuple[int, dict[str, str]]:
    header: dict[str, str] = {}
    for i, line in enumerate(lines):
        text = line.strip()
        if text.lower() == "endheader":
            return i, header
        if "=" in text:
            key, _, value = text.partition("=")
            header[key.strip().lower()] = value.strip()
    raise DataFormatError(
        f"{path}: malformed header: no 'endheader' line in its {len(lines)} lines "
        "(an OpenSim .mot/.sto file has key=value lines, then 'endheader', then the column labels)"
    )


def _header_int(header: dict[str, str], key: str, path: Path) -> int | None:
    if key.lower() not in header:
        return None
    try:
        value = header[key.lower()]
        if not value.isascii():  # int('١٢') is 12
            raise ValueError(value)
        return int(value)
    except ValueError:
        raise DataFormatError(f"{path}: header field {key}={header[key.lower()]!r} is not an integer") from None


def _locate_bad_cell(rows: list[list[str]], first_line: int, labels: list[str], path: Path) -> DataFormatError:
    for r, tokens in enumerate(rows):
        for c, token in enumerate(tokens):
            try:
                float(token)
            except ValueError:
                return DataFormatError(
                    f"{where(path, first_line + r, labels[c])}: expected a number, found {token!r}"
                )
    return DataFormatError(f"{path}: could not parse the table")  # pragma: no cover


def read_mot(
    path: str | Path,
    columns: Sequence[str] | None = None,
    *,
    subject: str = "",
    trial: str | None = None,
    rate: float | None = None,
    dtype: torch.dtype = torch.float32,
) -> Recording:
    """Read an OpenSim ``.mot`` or ``.sto`` file as a :class:`Recording` (angles in degrees, no segments).

    Args:
        path: the file.
        columns: joint names to keep, in this order (default: every column but ``time``).
        subject: subject identifier to store.
        trial: trial identifier (default: the file stem).
        rate: sampling rate in Hz (default: 1 / median time step).
        dtype: dtype of the values (times are always float64).

    Returns:
        The recording. When the header says ``inDegrees=no``, rotational columns (all but ``*_tx/_ty/_tz``) are
        converted to degrees.

    Raises:
        DataFileNotFoundError: no such file.
        DataFormatError: no ``endheader``, no ``time`` column, a missing requested column (the message lists the
            columns present), a row with the wrong number of cells or a non-numeric cell (file, line, column), a
            NaN/inf cell, times that do not increase strictly, ``nRows``/``nColumns`` that disagree with the table,
            a number written with non-ASCII characters (NumPy would read ``'١٢'`` as 12).

    Warns:
        TruncatedFileWarning: the file does not end with a line end (cut inside its last number?).

    Shape:
        ``values (T, D)``, ``times (T,)``.
    """
    path = check_file(path)
    raw_text = path.read_text(encoding="utf-8", errors="replace")
    lines = raw_text.splitlines()
    end, header = _parse_header(lines, path)
    body = [(i + 1, line) for i, line in enumerate(lines[end + 1 :], start=end + 1) if line.strip()]
    if not body:
        raise DataFormatError(f"{where(path, end + 1)}: no column labels after 'endheader'")
    label_line, label_text = body[0]
    labels = [c.strip() for c in (label_text.split("\t") if "\t" in label_text else label_text.split())]
    labels = [c for c in labels if c]
    if not labels or labels[0].lower() != "time":
        raise DataFormatError(f"{where(path, label_line)}: first column label must be 'time', found {labels[:3]}")
    if len(set(labels)) != len(labels):
        duplicates = sorted({c for c in labels if labels.count(c) > 1})
        raise DataFormatError(f"{where(path, label_line)}: duplicate column labels {duplicates}")
    rows = []
    for number, text in body[1:]:
        check_ascii_numbers(text, path, number, labels)
        tokens = text.split()
        if len(tokens) != len(labels):
            raise DataFormatError(
                f"{where(path, number)}: expected {len(labels)} values (one per column label), found {len(tokens)}"
            )
        rows.append(tokens)
    if not rows:
        raise DataFormatError(f"{path}: no data rows after the column labels (line {label_line})")
    first_line = body[1][0]
    line_numbers = [number for number, _ in body[1:]]
    try:
        table = np.asarray(rows, dtype=np.float64)
    except ValueError:
        raise _locate_bad_cell(rows, first_line, labels, path) from None
    bad = ~np.isfinite(table)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        n_bad = int(bad[r].sum())
        raise DataFormatError(
            f"{where(path, line_numbers[r], labels[c])}: {rows[r][c]!r} is not a finite number "
            f"({n_bad} such cells in this row); recordings must not contain gaps"
        )
    n_rows, n_columns = _header_int(header, "nRows", path), _header_int(header, "nColumns", path)
    if n_rows is not None and n_rows != len(rows):
        raise DataFormatError(f"{path}: header says nRows={n_rows} but the table has {len(rows)} rows")
    if n_columns is not None and n_columns != len(labels):
        raise DataFormatError(f"{path}: header says nColumns={n_columns} but line {label_line} has {len(labels)} labels")
    times = table[:, 0]
    steps = np.diff(times)
    if (steps <= 0).any():
        k = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise DataFormatError(
            f"{where(path, line_numbers[k], 'time')}: times must increase strictly, found {times[k]} after {times[k - 1]}"
        )
    warn_if_truncated(path, raw_text, len(lines))
    names = labels[1:]
    values = table[:, 1:]
    if header.get("indegrees", "yes").lower() == "no":
        rotational = [not n.endswith(_TRANSLATION_SUFFIXES) for n in names]
        values = values.copy()
        values[:, rotational] = np.degrees(values[:, rotational])
    if rate is None:
        # rounded so that 100 Hz files say 100.0, not 100.00000000000213 (float round-off of the time column)
        rate = round(1.0 / float(np.median(steps)), 6) if len(steps) else 1.0
    recording = Recording(
        times=torch.from_numpy(times.copy()),
        values=torch.from_numpy(values).to(dtype),
        joint_names=tuple(names),
        rate=rate,
        subject=subject,
        trial=path.stem if trial is None else trial,
        source=str(path),
    )
    return recording if columns is None else recording.select(list(columns))


read_sto = read_mot


def write_mot(path: str | Path, recording: Recording, name: str | None = None) -> Path:
    """Write ``recording`` as an OpenSim ``.mot`` file (``inDegrees=yes``), atomically.

    The file is written to a temporary file in the same folder and moved into place with ``os.replace``, so a
    reader never sees half a file. Segments and phase are not stored (the format has no place for them).
    float32 values are written with 9 significant digits and float64 with 17, so they read back exactly; times
    with 10 decimals.

    Args:
        path: destination.
        recording: what to write.
        name: first header line (default: the trial name).

    Returns:
        The path written.
    """
    path = Path(path)
    T, D = recording.values.shape
    digits = 9 if recording.values.dtype in (torch.float32, torch.float16, torch.bfloat16) else 17
    header = (
        f"{name or recording.trial or path.stem}\nversion=1\nnRows={T}\nnColumns={D + 1}\ninDegrees=yes\nendheader\n"
        + "\t".join(("time", *recording.joint_names))
        + "\n"
    )
    table = np.column_stack([recording.times.numpy(), recording.values.double().numpy()])
    fmt = ["%.10f"] + [f"%.{digits}g"] * D
    with atomic_open(path) as handle:
        handle.write(header)
        np.savetxt(handle, table, fmt=fmt, delimiter="\t")
    return path
