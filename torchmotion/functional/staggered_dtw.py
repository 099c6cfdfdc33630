"""Staggered SPRING rows: the windowed DTW's last row in ``X / every`` rows per model, fused for the predictor.

When the onset rule is applied every ``every`` samples and ``every`` divides ``X``, ``K = X / every`` SPRING rows
(:func:`~torchmotion.functional.streaming_dtw.spring_update`) restarted in turn -- row ``k`` emptied before each
sample index ``i`` with ``i % X = k every`` -- are exact: at an evaluation after ``c`` samples the row restarted at
``c - X`` holds exactly the paths that start in the window (see ``torchmotion.online.onset``).

Layout (``N + 1`` columns: a trailing one that never holds a path, the last real column's right neighbour):

* ``rows`` (B, M, K, N + 1): ``D(t, j)`` (for large batches, cells that cannot hold a live path may hold any larger
  cost, and the cells past a row's window are uninitialised memory, never read: see below); the trailing column
  holds ``BIG`` (no live width known, as the few-cells update writes) or ``(2**20 - w) BIG`` with ``w`` the row's
  *live width*, written by the large-batch update.
* ``start`` (B, M, K, N + 1), any integer dtype: the start of each cell's best path as an **offset** from the row's
  last restart index. Every path of row ``k`` starts at or after that restart, and the row restarts every ``X``
  samples, so offsets lie in ``[0, X)`` (``uint8`` for ``X <= 256``) and never change once written: a path that
  starts at sample ``t`` has offset ``(t - k every) mod X``. The row read after ``c`` samples (``every`` dividing
  ``c``, as the rule runs) restarted at ``c - X``: its absolute starts are ``c - X + offset``. (Indices count the
  samples a stream consumed: a skipped sample does not advance them.)

Large batches (from ``streaming_dtw._MANY_CELLS`` cells) advance only the columns that may hold a live path:
:mod:`torchmotion.functional.staggered_live`, where the proof that every decision is unchanged lives.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from torchmotion.functional import streaming_dtw
from torchmotion.functional.staggered_live import _CAP, LOOKAHEAD, NO_LIVE_COLUMN, _row_widths, staggered_advance
from torchmotion.functional.streaming_dtw import BIG

__all__ = ["StaggeredTables", "staggered_tables", "staggered_update", "staggered_advance", "staggered_match",
           "start_dtype", "LOOKAHEAD", "NO_LIVE_COLUMN"]


class StaggeredTables(NamedTuple):
    """Per-database constants of :func:`staggered_update` / :func:`staggered_match` (built once per database).

    Attributes:
        reference: the references laid out for one broadcast subtraction, ``(D, 1, M, 1, N + 1)`` (``N + 1``: a
            trailing column that never holds a path, so the last real column has a right neighbour).
        pad_cost: ``0`` on real reference samples, ``BIG`` on padding and the trailing column ``(M, 1, N + 1)``.
        restart_rows: ``restart_rows[p, k]``: row ``k`` restarts before the sample with index ``i``, ``i % X = p``
            ``(X, K)`` bool. restart_cost: ``BIG`` where a row restarts, else 0, ``(X, 1, K, 1)`` in the rows' dtype.
        first_offset: ``first_offset[p, 0, k, 0]``: the start offset, in row ``k``, of a path that starts at a
            sample with index ``i % X = p``: ``(p - k every) mod X`` ``(X, 1, K, 1)`` uint8 (int16 from ``X > 256``).
        pick: the row read by the rule after ``c`` samples, ``c % X = p``: ``pick[p] = p // every`` ``(X, 1, 1, 1)``.
        pick_age: that row restarted at ``c - pick_age[p]`` (``X`` when ``every`` divides ``c``) ``(X,)`` long.
        big: ``BIG`` as a 0-dim tensor of the rows' dtype (a Python scalar costs a conversion in every op).
        window: ``X``. first_end: first admissible end column ``j2`` (0-based, ``j2 > r2``).
        min_age: least admissible ``i2 - i1 + 1`` (``i2 - i1 > r1``).
        dead: ``1.1 r3`` (None: no ``r3`` given): for large batches the update skips the columns where no path
            can cost less (see :mod:`torchmotion.functional.staggered_live`).
    """

    reference: Tensor
    pad_cost: Tensor
    restart_rows: Tensor
    restart_cost: Tensor
    first_offset: Tensor
    pick: Tensor
    pick_age: Tensor
    big: Tensor
    window: int
    first_end: int
    min_age: int
    dead: float | None


def start_dtype(window: int) -> torch.dtype:
    """The smallest integer dtype that holds every start offset ``[0, X)`` of a window of ``X`` samples."""
    return torch.uint8 if window <= 256 else torch.int16 if window <= 2**15 else torch.int32


def staggered_tables(reference: Tensor, reference_mask: Tensor | None, window: int, every: int, r1: float,
                     r2: float, r3: float | None = None) -> StaggeredTables:
    """The constants of the staggered rows for one database (see :class:`StaggeredTables`).

    The integer bounds reproduce the comparisons of :func:`~torchmotion.functional.streaming_dtw.spring_match`
    exactly: ``j > r2`` and ``i2 - i1 > r1`` compare integers with a float in torch's default dtype.

    Shape:
        reference: (M, N, D); reference_mask: (M, N).
    """
    M, N, D = reference.shape
    K = window // every
    device = reference.device
    ref = torch.cat([reference, reference.new_zeros(M, 1, D)], 1).permute(2, 0, 1).reshape(D, 1, M, 1, N + 1)
    real = torch.ones(M, N, dtype=torch.bool, device=device) if reference_mask is None else reference_mask
    real = torch.cat([real, real.new_zeros(M, 1)], 1)
    pad_cost = torch.where(real, 0.0, BIG).to(reference.dtype).view(M, 1, N + 1)
    p = torch.arange(window, device=device)
    k = torch.arange(K, device=device)
    restart = (p[:, None] % every == 0) & (p[:, None] // every == k)  # (X, K)
    first_offset = torch.remainder(p[:, None] - k * every, window).to(start_dtype(window)).view(window, 1, K, 1)
    pick = (p // every).view(window, 1, 1, 1)
    pick_age = torch.where(p % every == 0, window, p % every)
    as_float = torch.get_default_dtype()
    first_end = math.floor(float(torch.tensor(r2, dtype=as_float))) + 1
    min_age = math.floor(float(torch.tensor(r1, dtype=as_float))) + 2
    big = torch.tensor(BIG, dtype=reference.dtype, device=device)
    dead = None if r3 is None or N + 1 >= _CAP else 1.1 * float(r3)
    restart_cost = (restart * big).to(reference.dtype).view(window, 1, K, 1)
    return StaggeredTables(ref.contiguous(), pad_cost, restart, restart_cost, first_offset,
                           pick, pick_age, big, int(window), int(first_end), int(min_age), dead)


def _many(cells: int) -> bool:
    """Whether an update of ``cells`` cells takes the large-batch path (never in a trace: data-dependent sizes)."""
    return cells >= streaming_dtw._MANY_CELLS and not torch.jit.is_tracing()


def staggered_update(rows: Tensor, start: Tensor, sample: Tensor, index: Tensor, tables: StaggeredTables,
                     valid: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """:func:`~torchmotion.functional.streaming_dtw.spring_update` of ``K = X / every`` rows per model, row ``k``
    restarted before each sample index ``i`` with ``i % X = k every``; bit for bit the same rows (on real
    reference samples; starts as offsets, see the module docstring) in fewer ops.

    The restart, the padding mask and the local-cost layout come from ``tables``; the recurrence is the one of
    ``spring_update`` (same operations in the same order, so the same rounding). For large batches (from
    ``streaming_dtw._MANY_CELLS`` cells) :func:`staggered_advance` runs instead; with ``tables.dead`` set it updates
    only the columns that may hold a live path: every cell below ``r3`` is still bit for bit the same (value and
    start), so the onset rule decides alike.

    Args:
        rows, start: the rows ``D(t-1, .)`` and the start offset of each cell's best path (``BIG`` / any when
            empty).
        sample: the new sample. index: its index, the number of samples the stream has consumed (a skipped sample
            does not advance it: offsets count from each row's restart by index).
        tables: :func:`staggered_tables` of the database.
        valid: False where the sample is skipped (rows returned unchanged).

    Returns:
        ``(rows, start)`` after the sample.

    Shape:
        rows, start: (B, M, K, N + 1) (start of any integer dtype, kept); sample: (B, D); index, valid: (B,).
    """
    B, D = sample.shape
    if _many(rows.numel()):
        streams = None if valid is None else valid.nonzero()[:, 0]
        if streams is not None:
            sample, index = sample.index_select(0, streams), index.index_select(0, streams)
        return staggered_advance(rows, start, sample, index, tables, streams)
    # few cells: fewest ops (and no data-dependent sizes, which a trace would freeze)
    big = tables.big
    phase = torch.remainder(index, tables.window)
    diff = tables.reference - sample.t().view(D, B, 1, 1, 1)
    d = (diff * diff).sum(0) + tables.pad_cost  # (B, M, 1, N + 1)
    c = d.cumsum(-1)
    restarted = torch.maximum(rows, tables.restart_cost.index_select(0, phase))  # (rows <= BIG)
    # diagonal predecessors: the row shifted right (its trailing column, never on a path, wraps to column 0)
    diag = restarted.roll(1, -1).add_(d, alpha=2)
    vert = restarted + d
    take_diag = diag <= vert
    arrive = torch.minimum(diag, vert, out=diag)  # take_diag ? diag : vert (a masked select costs more)
    arrive_start = torch.where(take_diag, start.roll(1, -1), start)
    # a new path starts at (t, 1) and wins there (rows >= 0): cost d(t, 1), start offset of this sample
    arrive[..., 0] = d[..., 0]
    arrive_start[..., 0] = tables.first_offset.index_select(0, phase)[..., 0]
    best, arg = torch.cummin(arrive.sub_(c), dim=-1)
    new_row = torch.minimum(best.add_(c), big)
    new_start = arrive_start.gather(-1, arg)  # (in the starts' dtype)
    if valid is not None:
        keep = valid.view(B, 1, 1, 1)
        new_row, new_start = torch.where(keep, new_row, rows), torch.where(keep, new_start, start)
    return new_row, new_start


def staggered_match(rows: Tensor, start: Tensor, count: Tensor, min_start: Tensor, tables: StaggeredTables,
                    streams: Tensor | None = None, live: bool = False) -> tuple[Tensor, Tensor, Tensor]:
    """The onset rule on the staggered row restarted ``X`` samples ago, the best match over all models at once.

    The row read after ``count`` samples is the one restarted at sample index ``count - X`` (when ``every`` divides
    ``count``, as the rule runs): it holds exactly the windowed DTW's last row and the start offset (from
    ``count - X``) of each cell's best path. The candidates are those of
    :func:`~torchmotion.functional.streaming_dtw.spring_match` (local minima, ``j2 > r2``, ``i2 - i1 > r1``, the
    start in the window and not before ``min_start``) except the cost condition: the lowest candidate over models
    and ends is returned, and it satisfies ``cost < r3`` exactly when some candidate does, so the caller's
    ``cost < r3`` decides as ``spring_match`` would, with the same cost, start and model (ties: the first model,
    then the first end).

    Args:
        streams: evaluate only these streams (indices; their results in this order), None: all.
        live: read only the columns below the rows' live widths (where large-batch updates record them; a row
            records none otherwise): the columns from ``w - 1`` on cost at least ``dead > r3`` and hold no match; they
            are read as ``BIG`` (past a row's window they are undefined). Rows of large-batch updates need it.

    Returns:
        ``(cost, start, model)`` of the lowest candidate (a cost of at least ``BIG`` where there is none);
        ``start`` in count units.

    Shape:
        rows, start: (B, M, K, N + 1); count, min_start: (B,); streams: (S,) long -> (B,) or (S,) each,
        start and model long.
    """
    M = rows.shape[1]
    N = rows.shape[-1] - 1
    j0 = tables.first_end
    if streams is None:
        B = rows.shape[0]
        phase = torch.remainder(count, tables.window)
        pick = tables.pick.index_select(0, phase)
    else:  # only the picked rows of those streams are read
        B = streams.shape[0]
        count, min_start = count.index_select(0, streams), min_start.index_select(0, streams)
        phase = torch.remainder(count, tables.window)
        k = tables.pick.view(-1).index_select(0, phase)
    last = None
    if live:  # the last candidate end and its right neighbour below every picked row's live width
        trailing = (rows[..., -1:].gather(2, pick.expand(B, M, 1, 1)) if streams is None
                    else rows[streams, :, k, -1:].unsqueeze(2))
        widths = _row_widths(trailing, N + 1)  # (B, M, 1, 1)
        N = min(N, int(widths.max()) - 1)
        if N <= j0:  # no row live past the first admissible end: no candidate
            none = torch.zeros(B, dtype=torch.long, device=rows.device)
            return tables.big.expand(B), none, none
        last = widths - j0  # the row's columns j0 - 1 + (w - j0) = w - 1 on cost >= dead, beyond undefined: BIG
    n = N - j0
    if streams is None:  # columns j0 - 1 .. N of the picked row: each candidate end j0 .. N - 1 with both neighbours
        row = rows[..., j0 - 1 : N + 1].gather(2, pick.expand(B, M, 1, n + 2))
        cand_start = start[..., j0:N].gather(2, pick.expand(B, M, 1, n))
    else:
        row = rows[streams, :, k, j0 - 1 : N + 1].unsqueeze(2)
        cand_start = start[streams, :, k, j0:N].unsqueeze(2)
    if last is not None:
        row.masked_fill_(torch.arange(n + 2, device=rows.device) >= last, BIG)
    cand = row[..., 1:-1]
    age = tables.pick_age.index_select(0, phase)
    restarted = count - age  # the picked row's restart: start = restarted + offset
    # not a candidate: not a local minimum, too young (offsets count from the restart), before min_start (or
    # before the window: offsets are >= 0)
    bad = ((cand >= row[..., :-2]) | (cand > row[..., 2:]) | (cand_start > (age - tables.min_age).view(B, 1, 1, 1))
           | (cand_start < (min_start - restarted).view(B, 1, 1, 1)))
    # BIG added where bad (a masked select costs more): candidates keep their cost, the others cost >= BIG
    best, flat = torch.add(cand, bad, alpha=BIG).view(B, -1).min(-1)
    offset = cand_start.view(B, -1).gather(1, flat[:, None])[:, 0]
    return best, restarted + offset, torch.div(flat, n, rounding_mode="floor")
