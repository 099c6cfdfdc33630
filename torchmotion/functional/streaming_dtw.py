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
start in the window (see ``torchmotion.online.onset``, ``onset_rows="staggered"``; the fused update of those
rows is in :mod:`torchmotion.functional.staggered_dtw`).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["BIG", "OnsetMatch", "streaming_dtw_update", "streaming_dtw_match", "soft_streaming_dtw_onset",
           "slot_starts", "spring_update", "spring_match"]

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
        rows: (*B, M, X, N); count: (*B,) -> cost, start (float64: an absolute index), end (expected, float),
        found: (*B, M).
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
    # the expected start as the newest index less the expected age (small: exact in float32 however long the
    # stream), added in float64 (absolute indices pass float32's 2**24 after 46.6 h at 100 Hz)
    age = (count.unsqueeze(-1) - 1 - starts).unsqueeze(-2).to(rows.dtype)
    start = (count - 1).to(torch.float64).unsqueeze(-1) - (prob.sum(-1) * age).sum(-1)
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


#: from this many cells the staggered rows' update is bound by passes over memory rather than by op count (see
#: torchmotion.functional.staggered_dtw; kept here, the one switch of every streaming-DTW path that tests flip)
_MANY_CELLS = 1 << 16
