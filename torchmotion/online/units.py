"""Does a stream use the database's units? A spread check before the thresholds (in the database's units) apply.

The onset rule and the phase belief compare the stream with the models in the models' own units (their spread
between demonstrations sets every threshold), so a stream in radians against a database learned in degrees would
simply never match: a silent miss. :func:`units_mismatch` compares, per joint, where the stream's samples lie and
how far they move with the database's range (its means' extremes widened by three spreads between demonstrations)
and says what looks wrong, or None.
"""

from __future__ import annotations

import warnings

import torch
from torch import Tensor

__all__ = ["units_mismatch", "check_stream_units", "UnitsWarning"]

#: a stream moving this many times more, or lying this many database ranges outside it, is in other units
#: (degrees against radians is a factor of 57)
_FACTOR = 10.0


class UnitsWarning(UserWarning):
    """A stream whose values do not look like they are in the database's units."""


def units_mismatch(Y: Tensor, joint_range: Tensor, joint_names, check_small: bool = True) -> str | None:
    """What looks wrong with the units of the streams ``Y``, or None.

    Per joint: the stream's finite samples against the database's range ``hi - lo``. A stream whose 5-95 % range
    is more than ten times the database's range, or with its median more than ten ranges outside it, is in larger
    units; with ``check_small`` (a recording long enough to hold a motion), one whose whole range (min to max) is
    less than a tenth of the database's is at rest throughout or in smaller units (radians against degrees: a 57th).

    Shape:
        Y: (*B, T, D); joint_range: (2, D) (lo, hi).
    """
    D = Y.shape[-1]
    flat = Y.detach().reshape(-1, D).to(torch.float64)
    lo, hi = (x.to(torch.float64) for x in joint_range)
    width = (hi - lo).clamp_min(torch.finfo(torch.float64).tiny)
    problems = []
    for d in range(D):
        x = flat[:, d]
        x = x[torch.isfinite(x)]
        if x.numel() < 2:
            continue
        q05, q50, q95 = torch.quantile(x, torch.tensor([0.05, 0.5, 0.95], dtype=torch.float64)).tolist()
        moves = q95 - q05
        # the smaller-units test on the whole range: a recording mostly at rest with one motion in it moves little
        # between its 5 and 95 % quantiles, but its motion spans the database's range
        extent = float(x.max() - x.min())
        w, a, b = float(width[d]), float(lo[d]), float(hi[d])
        outside = max(a - q50, q50 - b, 0.0) / w
        if moves > _FACTOR * w or outside > _FACTOR:
            problems.append(f"{joint_names[d]}: the stream moves {moves:.3g} around {q50:.3g}, the database's "
                            f"range is {a:.3g} .. {b:.3g} (in larger units than the database?)")
        elif check_small and _FACTOR * extent < w:
            problems.append(f"{joint_names[d]}: the stream moves only {extent:.3g} around {q50:.3g}, the database's "
                            f"range is {a:.3g} .. {b:.3g} (at rest throughout, or in smaller units than the "
                            f"database?)")
    if not problems:
        return None
    return ("the stream does not look like it is in the database's units (onset and phase thresholds are in the "
            "database's units, so nothing would match): " + "; ".join(problems))


def check_stream_units(Y: Tensor, tables, where: str = "MotionPredictor.run") -> str | None:
    """:func:`units_mismatch` of recordings ``Y`` (*B, T, D) against ``tables`` (a :class:`ModelTables`): the
    smaller-units test only for recordings at least as long as the database's shortest motion. Warns
    (``UnitsWarning``) and returns the message when it finds one."""
    long_enough = Y.shape[-2] >= float(tables.duration_samples.min())
    message = units_mismatch(Y, tables.joint_range, tables.joint_names, long_enough)
    if message is not None:
        warnings.warn(f"{where}: {message}", UnitsWarning, stacklevel=3)
    return message
