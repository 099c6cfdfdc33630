"""Streaming subsequence DTW for onset detection: one DP row update per new sample (paper III-B).

The paper runs, every 10 samples, a DTW of the last ``X`` observations (query, start free along the
query: ``D(i, 1) = d(i, 1)``) against each model's mean (reference), with the symmetric step pattern

    D(i, j) = d(i, j) + min(D(i-1, j-1) + d(i, j), D(i-1, j), D(i, j-1))     (symmetric2, d squared Euclidean)

and reads matches from the last row ``D(X, .)``. Recomputing that ``X x N`` window costs a sequential
loop over ``X`` rows. Here, as in SPRING (Sakurai et al. 2007), each new sample updates DP rows once;
unlike SPRING's single row, we keep one row per start in the window (``X`` rows, a ring buffer), so
``min_start D_start(t, j)`` is *exactly* the last row of the windowed DTW and the argmin is the start
``i1`` of its warping path: the window and the ``r1``/``r2``/``r3`` conditions keep their meaning. The
row update is vectorised over ``j``: with ``A_j = min(D(t-1, j-1) + 2 d_j, D(t-1, j) + d_j)`` and
``c_j = sum_{l <= j} d_l``, the horizontal recursion ``D(t, j) = min(A_j, D(t, j-1) + d_j)`` is
``c_j + cummin_{k <= j}(A_k - c_k)``. Soft-DTW replaces every min by the soft-min
``-gamma logsumexp(-./gamma)`` (``cummin`` becomes ``logcumsumexp``).

A path's first cell is ``(i1, 1)``; the first column never takes a vertical step (``D(i, 1) = d(i, 1)``),
as in the windowed DTW.

For thousands of streams the ``X`` rows per model are too much memory traffic. :func:`spring_update` keeps
SPRING's single row per model with the start of each cell's best path. Alone (``spring_match``, a match
kept only if its start lies in the window) it differs from the windowed DTW where the best path into a
cell starts before the window: the windowed DTW then reports a worse path that starts inside it, SPRING
nothing. When the rule is only applied every ``every`` samples and ``every`` divides ``X``, ``X / every``
SPRING rows restarted in turn (row ``k`` reset before each sample index ``i`` with ``i % X == k every``)
are exact: at an evaluation after ``c`` samples, the row restarted at ``c - X`` holds exactly the paths that
start in the window (see ``torchmotion.online.onset``, ``onset_rows="staggered"``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["BIG", "OnsetMatch", "streaming_dtw_update", "streaming_dtw_match", "soft_streaming_dtw_onset",
           "slot_starts", "spring_update", "spring_match", "StaggeredTables", "staggered_tables", "staggered_update",
           "staggered_match"]

#: Finite stand-in for +inf (keeps soft-min gradients finite); costs at or above it mean "no path".
BIG = 1e10


class OnsetMatch(NamedTuple):
    """Best valid match per model.

    Attributes:
        cost: DTW cost ``D(i2, j2)`` of the best valid match, ``BIG`` where none (*B, M).
        start: sample count ``i1`` where the match starts (float for the soft variant) (*B, M).
        end: reference index ``j2`` (0-based) where it ends (*B, M), long.
        found: whether a valid match exists (*B, M), bool.
    """

    cost: Tensor
    start: Tensor
    end: Tensor
    found: Tensor


def _softmin2(a: Tensor, b: Tensor, gamma: Tensor | float) -> Tensor:
    return -gamma * torch.logaddexp(-a / gamma, -b / gamma)


def streaming_dtw_update(
    rows: Tensor,
    sample: Tensor,
    reference: Tensor,
    slot: Tensor,
    reference_mask: Tensor | None = None,
    gamma: Tensor | float | None = None,
    valid: Tensor | None = None,
) -> Tensor:
    """Advance the per-start DP rows by one stream sample; the row in ``slot`` restarts at this sample.

    Args:
        rows: DP rows of the last ``X`` starts, ``BIG`` for empty slots.
        sample: the new stream sample.
        reference: each model's mean trajectory sampled at the stream rate (padded to a common ``N``).
        slot: which ring slot the new start overwrites (the oldest start), usually ``count % X``.
        reference_mask: False on padded reference samples.
        gamma: None for the hard DTW, else the soft-min temperature.
        valid: False where the sample must be skipped (rows returned unchanged).

    Returns:
        The updated rows.

    Shape:
        rows: (*B, M, X, N); sample: (*B, D); reference: (M, N, D); slot: (*B,) long;
        reference_mask: (M, N); valid: (*B,).
    """
    X = rows.shape[-2]
    d = (sample[..., None, None, :] - reference).pow(2).sum(-1)  # (*B, M, N)
    if reference_mask is not None:
        d = torch.where(reference_mask, d, torch.full_like(d, BIG))
    c = d.cumsum(-1)
    dd = d.unsqueeze(-2)
    diag = F.pad(rows[..., :-1], (1, 0), value=BIG) + 2 * dd
    vert = rows + dd
    first = torch.zeros(rows.shape[-1], dtype=torch.bool, device=rows.device)
    first[0] = True
    vert = torch.where(first, torch.full_like(vert, BIG), vert)  # no vertical step in the first column
    cc = c.unsqueeze(-2)
    if gamma is None:
        arrive = torch.minimum(diag, vert)
        new = cc + torch.cummin(arrive - cc, dim=-1).values
    else:
        arrive = _softmin2(diag, vert, gamma)
        new = cc - gamma * torch.logcumsumexp(-(arrive - cc) / gamma, dim=-1)
    new = new.clamp(max=BIG)
    is_slot = torch.arange(X, device=rows.device) == slot.unsqueeze(-1)  # (*B, X)
    new = torch.where(is_slot[..., None, :, None], cc.expand_as(new).clamp(max=BIG), new)
    if valid is not None:
        new = torch.where(valid[..., None, None, None], new, rows)
    return new


def slot_starts(count: Tensor, window: int) -> Tensor:
    """Sample count at which the row in each slot started, given ``count`` samples consumed.

    The newest sample has index ``count - 1`` and sits in slot ``(count - 1) % X``; slot ``k`` holds the
    latest start ``i <= count - 1`` with ``i % X == k`` (negative: slot still empty).

    Shape:
        count: (*B,) long -> (*B, X) long.
    """
    k = torch.arange(window, device=count.device)
    last = (count - 1).unsqueeze(-1)
    return last - torch.remainder(last - k, window)


def _local_minima(row: Tensor) -> Tensor:
    left = F.pad(row[..., :-1], (1, 0), value=float("inf"))
    right = F.pad(row[..., 1:], (0, 1), value=float("inf"))
    return (row < left) & (row <= right)


def streaming_dtw_match(
    rows: Tensor,
    count: Tensor,
    r1: float,
    r2: float,
    r3: float,
    min_start: Tensor | None = None,
) -> OnsetMatch:
    """The paper's onset rule on the current last row: local minima with ``i2 - i1 > r1``, ``j2 - 1 > r2``
    (1-based ``j2``), ``D(i2, j2) < r3``; the lowest-cost valid match per model.

    Args:
        rows: per-start DP rows after the newest sample (see :func:`streaming_dtw_update`).
        count: samples consumed so far (the newest has index ``count - 1`` = ``i2``).
        r1, r2, r3: the thresholds.
        min_start: earliest admissible start (e.g. the end of the previous motion): the window begins there.

    Shape:
        rows: (*B, M, X, N); count: (*B,); min_start: (*B,) -> fields (*B, M).
    """
    X = rows.shape[-2]
    starts = slot_starts(count, X)  # (*B, X)
    ok = starts >= 0
    if min_start is not None:
        ok = ok & (starts >= min_start.unsqueeze(-1))
    masked = torch.where(ok[..., None, :, None], rows, torch.full_like(rows, BIG))
    last_row, best_slot = masked.min(dim=-2)  # (*B, M, N): the windowed DTW's last row
    start = torch.gather(starts.unsqueeze(-2).expand(*best_slot.shape[:-1], X), -1, best_slot)
    j = torch.arange(rows.shape[-1], device=rows.device)
    i2 = (count - 1)[..., None, None]
    valid = _local_minima(last_row) & (j > r2) & (i2 - start > r1) & (last_row < r3)
    cost = torch.where(valid, last_row, torch.full_like(last_row, BIG))
    best_cost, end = cost.min(dim=-1)
    return OnsetMatch(best_cost, torch.gather(start, -1, end[..., None])[..., 0], end, valid.any(-1))


def soft_streaming_dtw_onset(
    rows: Tensor,
    count: Tensor,
    gamma: Tensor | float,
    r1: float,
    r2: float,
    min_start: Tensor | None = None,
) -> OnsetMatch:
    """Differentiable onset from soft-DTW rows: the Gibbs distribution over (start, end) cells.

    ``p(i1, j2) ∝ exp(-D_soft(i1; t, j2) / gamma)`` over admissible starts (``i2 - i1 > r1``, inside the
    window) and ends (``j2 - 1 > r2``); the cost is the soft-min ``-gamma logsumexp(-D/gamma)`` over those
    cells and the onset the expected start. It is the gradient of that soft cost with respect to the
    per-start costs, so it moves smoothly with ``gamma`` and the observations. The caller compares the
    cost with ``r3`` to decide whether a motion starts (local minima are not required here: the soft
    rule weighs every end).

    Shape:
        rows: (*B, M, X, N); count: (*B,) -> cost, start (float), end (expected, float), found: (*B, M).
    """
    X, N = rows.shape[-2:]
    starts = slot_starts(count, X)
    ok = (starts >= 0) & ((count - 1).unsqueeze(-1) - starts > r1)
    if min_start is not None:
        ok = ok & (starts >= min_start.unsqueeze(-1))
    j = torch.arange(N, device=rows.device)
    cell_ok = ok[..., None, :, None] & (j > r2)
    logits = torch.where(cell_ok, -rows / gamma, torch.full_like(rows, -BIG))
    flat = logits.flatten(-2)
    lse = torch.logsumexp(flat, -1)
    prob = torch.exp(flat - lse.unsqueeze(-1)).unflatten(-1, (X, N))
    start = (prob.sum(-1) * starts.unsqueeze(-2).to(rows.dtype)).sum(-1)
    end = (prob.sum(-2) * j.to(rows.dtype)).sum(-1)
    found = lse > -BIG / 2  # some admissible cell holds a real path
    cost = torch.where(found, -gamma * lse, torch.full_like(lse, BIG))
    return OnsetMatch(cost, start, end, found)


def spring_update(
    row: Tensor,
    start: Tensor,
    sample: Tensor,
    reference: Tensor,
    index: Tensor,
    reference_mask: Tensor | None = None,
    valid: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """SPRING: one DP row per model with start tracking, start free along the stream.

    Args:
        row: ``D(t-1, .)`` per model (``BIG`` initially). start: the start index of each cell's best path.
        sample: the new sample. reference: model means at the stream rate. index: the new sample's index.
        reference_mask: False on padded reference samples. valid: False where the sample is skipped.

    Returns:
        ``(row, start)`` after the sample.

    Shape:
        row, start: (*B, M, N) or (*B, M, K, N) (``K`` rows restarted at different times; start int32 or long);
        sample: (*B, D); reference: (M, N, D); index: (*B,) long.
    """
    d = (sample[..., None, None, :] - reference).pow(2).sum(-1)  # (*B, M, N)
    if reference_mask is not None:
        d = torch.where(reference_mask, d, torch.full_like(d, BIG))
    extra = row.dim() - d.dim()
    d = d.view(*d.shape[:-1], *([1] * extra), d.shape[-1])
    # (the starts keep their own integer dtype: int32 halves the predictor's row traffic)
    index = index.to(start.dtype).view(*index.shape, *([1] * (row.dim() - index.dim())))
    c = d.cumsum(-1)
    # A new path starts at (t, 1): the diagonal predecessor of column 1 is -d(t, 1) with start `index`, so
    # its diagonal arrival is exactly d(t, 1) (-a + 2a == a in floating point) and wins (rows are >= 0).
    # (Two full-size `where` passes fewer than overwriting column 1 afterwards: hot path for many streams.)
    lead = row.shape[:-1]
    diag = torch.cat([-d[..., :1].expand(*lead, 1), row[..., :-1]], -1) + 2 * d
    diag_start = torch.cat([index.expand(*lead, 1), start[..., :-1]], -1)
    vert = row + d
    take_diag = diag <= vert
    arrive = torch.where(take_diag, diag, vert)
    arrive_start = torch.where(take_diag, diag_start, start)
    best, arg = torch.cummin(arrive - c, dim=-1)
    new_row = (c + best).clamp(max=BIG)
    new_start = torch.gather(arrive_start, -1, arg)
    if valid is not None:
        keep = valid.view(*valid.shape, *([1] * (row.dim() - valid.dim())))
        new_row, new_start = torch.where(keep, new_row, row), torch.where(keep, new_start, start)
    return new_row, new_start


def spring_match(
    row: Tensor, start: Tensor, index: Tensor, window: int, r1: float, r2: float, r3: float,
    min_start: Tensor | None = None,
) -> OnsetMatch:
    """The onset rule on SPRING's row: local minima with ``i2 - i1 > r1``, ``j2 - 1 > r2``, cost ``< r3`` and
    the start inside the window (``i1 > i2 - X``, and ``i1 >= min_start``).

    Shape:
        row, start: (*B, M, N); index: (*B,) index ``i2`` of the newest sample -> fields (*B, M).
    """
    j = torch.arange(row.shape[-1], device=row.device)
    i2 = index[..., None, None]
    valid = _local_minima(row) & (j > r2) & (i2 - start > r1) & (row < r3) & (start > i2 - window)
    if min_start is not None:
        valid = valid & (start >= min_start[..., None, None])
    cost = torch.where(valid, row, torch.full_like(row, BIG))
    best_cost, end = cost.min(dim=-1)
    return OnsetMatch(best_cost, torch.gather(start, -1, end[..., None])[..., 0], end, valid.any(-1))


# ----- staggered SPRING rows, fused for the predictor's hot path --------------------------------------------

#: from this many cells (B M K (N + 1)) on the update is bound by passes over memory rather than by op count
_MANY_CELLS = 1 << 16


class StaggeredTables(NamedTuple):
    """Per-database constants of :func:`staggered_update` / :func:`staggered_match` (built once per database).

    Attributes:
        reference: the references laid out for one broadcast subtraction, ``(D, 1, M, 1, N + 1)`` (``N + 1``: a
            trailing column that never holds a path, so the last real column has a right neighbour).
        pad_cost: ``0`` on real reference samples, ``BIG`` on padding and the trailing column ``(M, 1, N + 1)``.
        restart: ``restart[p, 0, k, 0]``: row ``k`` restarts before the sample with index ``i``, ``i % X = p``
            ``(X, 1, K, 1)`` bool.
        restart_rows: the same as ``(X, K)``.
        pick: the row read by the rule after ``c`` samples, ``c % X = p``: ``pick[p] = p // every`` ``(X, 1, 1, 1)``.
        first_column: True on column 0 ``(N + 1,)``. big: ``BIG`` as a 0-dim tensor of the rows' dtype (a Python
            scalar costs a conversion in every op).
        window: ``X``. first_end: first admissible end column ``j2`` (0-based, ``j2 > r2``).
        min_age: least admissible ``i2 - i1 + 1`` (``i2 - i1 > r1``).
        dead: ``1.1 r3`` (None: no ``r3`` given): for large batches the update skips the columns where no path
            can cost less (see :func:`staggered_update`).
    """

    reference: Tensor
    pad_cost: Tensor
    restart: Tensor
    restart_rows: Tensor
    pick: Tensor
    first_column: Tensor
    big: Tensor
    window: int
    first_end: int
    min_age: int
    dead: float | None


def staggered_tables(reference: Tensor, reference_mask: Tensor | None, window: int, every: int, r1: float,
                     r2: float, r3: float | None = None) -> StaggeredTables:
    """The constants of the staggered rows for one database (see :class:`StaggeredTables`).

    The integer bounds reproduce the comparisons of :func:`spring_match` exactly: ``j > r2`` and ``i2 - i1 > r1``
    compare integers with a float in torch's default dtype.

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
    restart = ((p[:, None] % every == 0) & (p[:, None] // every == k)).view(window, 1, K, 1)
    pick = (p // every).view(window, 1, 1, 1)
    as_float = torch.get_default_dtype()
    first_end = math.floor(float(torch.tensor(r2, dtype=as_float))) + 1
    min_age = math.floor(float(torch.tensor(r1, dtype=as_float))) + 2
    first_column = torch.arange(N + 1, device=device) == 0
    big = torch.tensor(BIG, dtype=reference.dtype, device=device)
    return StaggeredTables(ref.contiguous(), pad_cost, restart, restart.view(window, K), pick, first_column, big,
                           int(window), int(first_end), int(min_age), None if r3 is None else 1.1 * float(r3))


def staggered_update(rows: Tensor, start: Tensor, sample: Tensor, index: Tensor, tables: StaggeredTables,
                     valid: Tensor | None = None, streams: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """:func:`spring_update` of ``K = X / every`` rows per model, row ``k`` restarted before each sample index
    ``i`` with ``i % X = k every``; bit for bit the same rows (on real reference samples) in fewer ops.

    The restart, the padding mask and the local-cost layout come from ``tables``; the recurrence is the one of
    :func:`spring_update` (same operations in the same order, so the same rounding). For large batches (from
    ``_MANY_CELLS`` cells) with ``tables.dead`` set, the recurrence runs only on the columns where a path may
    cost less than ``dead``: every cell that costs less than ``r3`` is still bit for bit the same (value and
    start), the others cost at least ``r3`` (see :func:`_many_cells_update`), so the onset rule decides alike.

    Args:
        rows, start: the rows ``D(t-1, .)`` and the start of each cell's best path (``BIG`` / any when empty).
        sample: the new sample. index: its index. tables: :func:`staggered_tables` of the database.
        valid: False where the sample is skipped (rows returned unchanged).
        streams: update only these streams (``sample``, ``index`` and ``valid`` are theirs) and return only their
            rows: ``staggered_update(rows[streams], start[streams], ...)``, bit for bit, for large batches without
            copying the columns that the update does not read.

    Returns:
        ``(rows, start)`` after the sample.

    Shape:
        rows, start: (B, M, K, N + 1) (start int32 or long, kept); sample: (B, D) or (S, D); index: (B,) or (S,)
        long; valid: (B,) or (S,); streams: (S,) long.
    """
    S = rows.shape[0] if streams is None else streams.shape[0]
    many = S * rows[0].numel() >= _MANY_CELLS and not torch.jit.is_tracing()
    if streams is not None and (not many or valid is not None):  # every column of those streams is read
        rows, start, streams = rows.index_select(0, streams), start.index_select(0, streams), None
    B, D = sample.shape
    big = tables.big
    phase = torch.remainder(index, tables.window)
    diff = tables.reference - sample.t().view(D, B, 1, 1, 1)
    d = (diff * diff).sum(0) + tables.pad_cost  # (B, M, 1, N + 1)
    c = d.cumsum(-1)
    # few cells: fewest ops (and no data-dependent sizes, which a trace would freeze)
    if not many:
        restarted = torch.where(tables.restart.index_select(0, phase), big, rows)
        # diagonal predecessors: the row shifted right (its trailing column, never on a path, wraps to column 0)
        diag = restarted.roll(1, -1).add_(d, alpha=2)
        vert = restarted + d
        take_diag = diag <= vert
        first = tables.first_column
        # a new path starts at (t, 1) and wins there (rows >= 0): cost d(t, 1), start `index`
        arrive = torch.where(first, d, torch.where(take_diag, diag, vert))
        arrive_start = torch.where(first, index.to(start.dtype).view(B, 1, 1, 1),
                                   torch.where(take_diag, start.roll(1, -1), start))
        best, arg = torch.cummin(arrive.sub_(c), dim=-1)
        new_row = torch.minimum(best.add_(c), big)
        new_start = arrive_start.gather(-1, arg)
    else:  # many cells: fewest passes over them, and only over the columns that may hold a live path
        new_row, new_start = _many_cells_update(rows, start, d, c, index, phase, tables, valid, streams)
    if valid is not None:
        keep = valid.view(B, 1, 1, 1)
        new_row, new_start = torch.where(keep, new_row, rows), torch.where(keep, new_start, start)
    return new_row, new_start


def _live_width(start: Tensor, dead: float | None, n_columns: int | None = None) -> int:
    """``W + 1``: the rows' columns ``>= W`` cost at least ``dead`` (every row of the batch; ``N + 1``: unknown).

    ``start[..., N]`` (the trailing column's start, never read otherwise) holds ``-(W + 1)`` when every cell of
    the row at columns ``>= W`` costs at least ``dead`` (written by :func:`_many_cells_update`; any other value:
    unknown). ``n_columns``: ``N + 1`` where ``start`` holds only that trailing column.
    """
    N1 = start.shape[-1] if n_columns is None else n_columns
    if dead is None:
        return N1
    meta = start[..., -1]
    return min(int(torch.where(meta < 0, -meta, N1).max()), N1)


def _many_cells_update(rows, start, d, c, index, phase, tables: StaggeredTables, valid, streams=None):
    """The staggered update by fewest passes, the recurrence only on the columns where a live path may arrive.

    With every cell at columns ``>= W`` costing at least ``dead`` (``1.1 r3``, see :func:`_live_width`), every
    arrival ``A_k = min(D(t-1, k-1) + 2 d_k, D(t-1, k) + d_k)`` with ``k > W`` costs at least ``dead`` too, so a
    cell ``j > W`` that costs less than ``r3`` is reached horizontally from the best cell ``<= W``: its cost
    ``c_j + min_{k <= W}(A_k - c_k)`` is the cummin's value at ``W`` plus ``c_j``, bit for bit the full
    recurrence, and its start that cell's. Cells that cost at least ``r3`` may cost more than with the full
    recurrence (they are never part of a match, never cheaper than one, and stay at least ``r3``): the onset
    rule decides exactly as with the full recurrence (tests/online/test_onset.py).

    ``streams``: update those streams only (see :func:`staggered_update`): only their first ``W + 1`` columns are
    gathered, the only ones read.
    """
    N1 = rows.shape[-1]
    big = tables.big
    w = _live_width(start if streams is None else start[..., -1:].index_select(0, streams), tables.dead, N1)
    if streams is not None:
        rows, start = rows[..., :w].index_select(0, streams), start[..., :w].index_select(0, streams)
    B = rows.shape[0]
    dw, cw = d[..., :w], c[..., :w]
    lead = rows.shape[:-1]
    # the diagonal predecessor of column 1 is -d(t, 1): a new path starts there (see spring_update)
    diag = torch.cat([dw[..., :1].neg().expand(*lead, 1), rows[..., : w - 1]], -1).add_(dw, alpha=2)
    vert = rows[..., :w] + dw
    take_diag = diag <= vert
    diag_start = torch.cat([index.to(start.dtype).view(B, 1, 1, 1).expand(*lead, 1), start[..., : w - 1]], -1)
    arrive_start = torch.where(take_diag, diag_start, start[..., :w], out=diag_start)
    best, arg = torch.cummin(torch.minimum(diag, vert, out=diag).sub_(cw), dim=-1)
    new_row = rows.new_empty((*lead, N1))
    new_start = start.new_empty((*lead, N1))
    if w < N1:  # beyond column W: the horizontal continuation of the best path into column W
        torch.minimum(c[..., w:] + best[..., w - 1 : w], big, out=new_row[..., w:])
    torch.minimum(best.add_(cw), big, out=new_row[..., :w])
    torch.gather(arrive_start, -1, arg, out=new_start[..., :w])
    if w < N1:
        new_start[..., w:] = new_start[..., w - 1 : w]
    # a restarted row holds only the new paths: cost c(t, j) (horizontal from (t, 1)), start `index`
    # (what the recurrence gives an empty row, bit for bit) -- written into the few rows that restart
    hit = tables.restart_rows.index_select(0, phase)
    if valid is not None:
        hit = hit & valid[:, None]
    b, k = hit.nonzero(as_tuple=True)
    new_row[b, :, k] = torch.minimum(c[b, :, 0], big)
    new_start[b, :, k] = index[b].to(start.dtype).view(-1, 1, 1)
    if tables.dead is not None:  # the next update's W + 1
        live = (new_row.amin((0, 1, 2)) < tables.dead).nonzero()
        new_start[..., -1] = -(int(live.max()) + 2 if live.numel() else 1)
    return new_row, new_start

def staggered_match(rows: Tensor, start: Tensor, count: Tensor, min_start: Tensor, tables: StaggeredTables,
                    streams: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """The onset rule on the staggered row restarted ``X`` samples ago, the best match over all models at once.

    The row read after ``count`` samples is the one restarted at sample index ``count - X``: it holds exactly
    the windowed DTW's last row and the start of each cell's best path. The candidates are those of
    :func:`spring_match` (local minima, ``j2 > r2``, ``i2 - i1 > r1``, the start in the window and not before
    ``min_start``) except the cost condition: the lowest candidate over models and ends is returned, and it
    satisfies ``cost < r3`` exactly when some candidate does, so the caller's ``cost < r3`` decides as
    :func:`spring_match` would, with the same cost, start and model (ties: the first model, then the first end).

    Args:
        streams: evaluate only these streams (indices; their results in this order), None: all.

    Returns:
        ``(cost, start, model)`` of the lowest candidate (``BIG`` cost where there is none).

    Shape:
        rows, start: (B, M, K, N + 1); count, min_start: (B,); streams: (S,) long -> (B,) or (S,) each,
        start of the starts' dtype, model long.
    """
    M = rows.shape[1]
    N = rows.shape[-1] - 1
    j0 = tables.first_end
    n = N - j0
    if streams is None:
        B = rows.shape[0]
        pick = tables.pick.index_select(0, torch.remainder(count, tables.window))
        # columns j0 - 1 .. N of the picked row: each candidate end j0 .. N - 1 with both neighbours
        row = rows[..., j0 - 1 :].gather(2, pick.expand(B, M, 1, n + 2))
        cand_start = start[..., j0:N].gather(2, pick.expand(B, M, 1, n))
    else:  # only the picked rows of those streams are read
        B = streams.shape[0]
        count, min_start = count.index_select(0, streams), min_start.index_select(0, streams)
        k = tables.pick.view(-1).index_select(0, torch.remainder(count, tables.window))
        row = rows[streams, :, k, j0 - 1 :].unsqueeze(2)
        cand_start = start[streams, :, k, j0:N].unsqueeze(2)
    cand = row[..., 1:-1]
    at = count.view(B, 1, 1, 1)
    early = torch.maximum(at - tables.window, min_start.view(B, 1, 1, 1))
    ok = (cand < row[..., :-2]) & (cand <= row[..., 2:]) & (cand_start >= early) & (cand_start <= at - tables.min_age)
    best, flat = torch.where(ok, cand, tables.big).view(B, -1).min(-1)
    return best, cand_start.view(B, -1).gather(1, flat[:, None])[:, 0], torch.div(flat, n, rounding_mode="floor")
