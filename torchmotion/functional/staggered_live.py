"""The staggered rows of many streams, advanced on their live columns only (large batches of
:func:`~torchmotion.functional.staggered_dtw.staggered_update`; the layout is described there).

Large batches (from ``streaming_dtw._MANY_CELLS`` cells) skip the columns where no path can cost less than
``dead = 1.1 r3``. Writing ``G`` for the generic rows (every column updated) and ``S`` for the stored ones, a row of
live width ``w`` (recorded in its trailing column) has the *window* ``[0, min(N + 1, w + LOOKAHEAD))``, and the
update keeps

    (R)  only the window and the trailing column of a row are defined: every other cell (value and start) is
         uninitialised memory (any bits, NaN included) and is never read;
    (E)  G < r3  =>  S = G, and the same start;       (F)  S >= min(G, dead);
    (W)  every column >= w - 1 of a row with live width w holds S >= dead,

(E) to (W) on the window's cells. Only exact starts matter: a cell's start is copied from the arrival that wins it,
a cell below ``r3`` is won from a predecessor below ``r3`` (see below), exact by (E), and the rule uses the start of
a match only (below ``r3``); the starts of the other cells may hold anything. The onset rule decides alike on ``S``
and ``G``: it reads the picked row up to the widest one's ``w - 1`` (columns from ``w - 1`` hold no match by (W)),
the columns from the row's own ``w - 1`` on read as ``BIG`` (undefined beyond its window, (R)); it only takes cells
below ``r3`` (exact by (E)) and compares them with their neighbours, which are exact or, by (E) and (F), at least
``r3`` in both (``BIG`` too).

The update reads each row on its window, with ``BIG`` from the window's end to its group's width (those columns are
``>= w - 1``: ``BIG`` satisfies (F) and (W) there). On it, it runs the generic recurrence: a cell below ``r3`` is
reached from predecessors below ``r3`` (costs only grow along a path), exact by (E), while an arrival from a
non-exact predecessor costs at least ``dead`` by (F) -- ``0.1 r3`` above any cell it could change, far more than
the rounding of the ``c_j + (A_k - c_k)`` form -- so (E) and (F) hold where it writes. When the last new cell costs
at least ``dead``, the generic cells beyond are reached only horizontally from it or from cells whose stored values
are ``>= dead`` (W), so by (E) they cost at least ``r3``: (E) holds beyond (and (F), as the new cells written there,
``BIG``, are ``>= dead``). Rows whose last new cell is below ``dead`` are recomputed on every column. The new live
width of every row of a (stream, model) pair is ``2 +`` the last column below ``dead`` in any of the pair's rows
(``1``: none), which is (W), and at most the width it was computed at: the next window lies within that width plus
``LOOKAHEAD`` columns, which are written ``BIG`` (R). The rows of a pair share their local costs and (so) their live
width: pairs are grouped by window, and each group is advanced at once. A pair without a live column (width 1: every
window cell ``>= dead``) whose new sample costs ``d(t, 1) >= dead`` on its model's first sample keeps none, and its
rows are neither read nor written (new uninitialised rows get ``BIG`` on its window): a new path costs at least
``d(t, 1)`` (costs only grow along the row) and every other one arrives from a cell ``>= dead``, so its new cells are
``>= dead`` (F), and its generic costs are at least ``r3`` (those before were, by (E)), so (E) holds; its width 1 is
written (W).
Forgotten rows get the same window and no live width; copied rows keep theirs; ``onset.init_rows`` and
``onset.reset_rows`` write whole rows (``BIG``, no live width).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import torch
from torch import Tensor

from torchmotion.functional.streaming_dtw import BIG

if TYPE_CHECKING:
    from torchmotion.functional.staggered_dtw import StaggeredTables

__all__ = ["staggered_advance", "defined_rows", "LOOKAHEAD", "NO_LIVE_COLUMN"]

#: columns read beyond a row's live width: a live band's front moves about a column a sample (at most two for
#: streams a little faster than the model); rows whose band moved further are recomputed on every column (at 1,000
#: paper-like streams: 0.4 times a step, 7 pairs, against 10k cells a step more with 4 columns)
LOOKAHEAD = 2


#: live widths are recorded below this many columns (see :func:`_encode_width`; longer rows update every column)
_CAP = 1 << 20

#: the trailing-column value of a row without a live column (live width 1): empty rows, forgotten rows
NO_LIVE_COLUMN = (_CAP - 1) * BIG


def _encode_width(width: Tensor) -> Tensor:
    """The trailing-column value that records a live width: ``(CAP - w) BIG`` (never below a real cell's ``BIG``;
    ``BIG`` itself, as the few-cells update writes, reads as ``CAP - 1``: every column)."""
    return (_CAP - width) * BIG


def _row_widths(trailing: Tensor, n_columns: int) -> Tensor:
    """Live width of each row from its trailing column (``N + 1`` where none is recorded, e.g. ``BIG``), long."""
    return (_CAP - torch.round(trailing / BIG)).clamp_(max=n_columns).long()


def _split(counts: Tensor, overhead: int) -> list[tuple[int, int]]:
    """Groups ``(low, window)`` of the windows counted in ``counts`` (``counts[v]``: how many have window ``v``):
    each group holds the windows in ``(low, window]`` and is computed at ``window``.

    The top group is peeled off where that saves the most cells, while the saving exceeds ``overhead`` cells (the
    cost of one more group's ops): a few groups, most cells of the narrow rows skipped. (On the windows sorted,
    rows ``[0, i]`` at window ``w[i]`` instead of ``top`` save ``(i + 1) (top - w[i])``, the most at the last ``i``
    of each window value ``v``: ``C(v) (top - v)`` with ``C`` the cumulated counts; the first best ``v`` is the
    sorted rows' first best ``i``. Grouping by value needs no sort, and the groups list each row in memory order.)
    """
    cum = counts.cumsum(0)  # C(v): the windows <= v
    values = torch.arange(counts.shape[0], device=counts.device)
    top = int(values.masked_select(counts > 0).max())
    groups = []
    while True:
        best, at = (top - values[:top]).mul_(cum[:top]).max(0)
        if int(best) <= overhead:
            groups.append((-1, top))
            return groups
        at = int(at)
        groups.append((at, top))
        top = at


def _advance_rows(x: Tensor, s: Tensor, d: Tensor, c: Tensor, first: Tensor) -> tuple[Tensor, Tensor]:
    """The recurrence of ``spring_update`` on the rows of (stream, model) pairs (same operations in the same order:
    the same rounding).

    Shape:
        x, s: (P, K, W) (``x`` is consumed); d, c: (P, 1, W); first: (P, K) the start offset of a path starting at
        this sample -> (P, K, W) each.
    """
    W = x.shape[-1]
    # the diagonal arrivals x(j - 1) + 2 d(j), in one pass; column 1's predecessor is -d(t, 1), a new path
    # starting there (see spring_update), which arrives at -d + 2 d = d(t, 1) exactly
    diag = torch.empty_like(x)
    diag[..., :1] = d[..., :1]
    torch.add(x[..., : W - 1], d[..., 1:], alpha=2, out=diag[..., 1:])
    vert = x.add_(d)
    take_diag = diag <= vert
    # the arrivals' starts, take_diag ? diagonal : vertical, in integer arithmetic (exact, wrapping or not; a
    # masked select costs several times more here)
    arrive_start = torch.cat([first.to(s.dtype)[..., None], s[..., : W - 1]], -1).sub_(s).mul_(take_diag).add_(s)
    best, arg = torch.cummin(torch.minimum(diag, vert, out=diag).sub_(c), dim=-1)
    # (not clamped to BIG: a cost above BIG is as dead, and every cell is at most c_j, a path starting here)
    return best.add_(c), arrive_start.gather(-1, arg)


def _last_live(new: Tensor, at: Tensor, dead: float) -> Tensor:
    """``1 +`` the last column below ``dead`` in any of the ``K`` rows of each pair (0: none), float; by arithmetic
    (no masked select), on the pair's least cost per column (a ``K``-th of the cells).

    Shape:
        new: (P, K, W); at: ``1, 2, ..., W`` (W,) in the rows' dtype -> (P,).
    """
    return (dead - new.amin(1)).sign_().mul_(at).amax(-1).clamp_min_(0)


#: one more group of pairs costs about as much as this many cells (its ~60 ops against ~10-15 ns a cell)
_GROUP_CELLS = 24000


class _Batch(NamedTuple):
    """What every group of one large-batch update reads (see :func:`staggered_advance`)."""

    rows: Tensor  # (B M K, N + 1) the input rows, flat
    start: Tensor
    out: Tensor  # the new rows, flat
    out_start: Tensor
    row_ids: Tensor  # (S M, K) flat row of each advancing pair's rows
    sample: Tensor  # (D, S) the advancing streams' samples
    restart: Tensor | None  # (S, K) bool: the row restarts before this sample (None: none does)
    first: Tensor  # (S, K) the start offset of a path that starts at this sample
    at: Tensor  # 1, 2, ..., N + 1 in the rows' dtype
    live: Tensor  # (S M,) `_last_live` of each advancing pair, written by its group (its rows' trailing columns
    # are written once, after every group)
    columns: Tensor  # 0, 1, ..., N long


def staggered_advance(rows: Tensor, start: Tensor, sample: Tensor, index: Tensor, tables: StaggeredTables,
                      streams: Tensor | None = None, forget: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """The staggered update of many streams by live columns: new full-size rows, ``streams`` advanced.

    The rows of each (stream, model) pair are read on their window only (their live width plus :data:`LOOKAHEAD`
    columns; see the module docstring for why every cell below ``r3`` is then bit for bit the generic one): the
    pairs are grouped by window, each group gathered, advanced and written into the new rows; pairs without a live
    column whose new sample cannot start one are neither read nor written. Without ``tables.dead`` every column is
    updated.

    The new rows are a copy of ``rows`` unless ``forget`` is given or every stream advances: then they start
    uninitialised (nothing written but what is read later: each row's window, (R) in the module docstring; only
    the streams neither advanced nor forgotten are copied), and each advanced row is written on its group's width
    and ``BIG`` on the ``LOOKAHEAD`` columns past it, the rows left alone and the forgotten ones on the window of
    a row without a live column. Without ``tables.dead`` (every column read) they start ``BIG``.

    Args:
        rows, start: as :func:`~torchmotion.functional.staggered_dtw.staggered_update`.
        sample, index: the new sample and its index for each stream in ``streams``.
        streams: the streams that advance (indices, each once; increasing is fastest; None: all); the other
            streams' rows are copied.
        forget: the streams (not in ``streams``) whose rows nothing reads before they are emptied (the predictor's
            streams inside a motion, emptied by :func:`~torchmotion.online.onset.reset_rows` when it ends): their
            new rows are empty (the window of a row without a live column ``BIG``, no live width recorded; the
            other cells and the starts undefined) instead of copied. None: none.

    Returns:
        ``(rows, start)``: new tensors (the inputs are not modified).

    Shape:
        rows, start: (B, M, K, N + 1); sample: (S, D); index: (S,) long; streams: (S,) long (S = B when None);
        forget: (B,) bool.
    """
    B, M, K, N1 = rows.shape
    S = sample.shape[0]
    new_rows, new_start = _new_rows(rows, start, streams, forget, tables.dead is not None)
    if S == 0:
        return new_rows, new_start
    device = rows.device
    # (stream, model) pairs: the K rows of a pair share their local costs (and nearly always their live width)
    first_row = torch.arange(0, B * M * K, K, device=device) if streams is None else (
        streams[:, None] * (M * K) + torch.arange(0, M * K, K, device=device)).view(-1)
    phase = torch.remainder(index, tables.window)
    restart = tables.restart_rows.index_select(0, phase)  # (S, K) bool
    # flat rows: index ops on 2-d row views take their fast paths (on (pair, row, column) views, per element)
    batch = _Batch(rows.view(-1, N1), start.view(-1, N1), new_rows.view(-1, N1), new_start.view(-1, N1),
                   first_row[:, None] + torch.arange(K, device=device), sample.t(),
                   restart if bool(restart.any()) else None,
                   tables.first_offset.view(tables.window, K).index_select(0, phase),
                   torch.arange(1, N1 + 1, dtype=rows.dtype, device=device),
                   torch.zeros(S * M, dtype=rows.dtype, device=device), torch.arange(N1, device=device))
    if tables.dead is None:  # (full rows: every column defined and read)
        _advance_pairs(batch, torch.arange(S * M, device=device), N1, tables, None)
        return new_rows, new_start
    widths = _row_widths(batch.rows[:, -1].index_select(0, batch.row_ids.view(-1)), N1).view(-1, K).amax(-1)
    # pairs without a live column whose new sample costs at least `dead` on their model's first sample stay
    # without one (see the module docstring): not read nor written (their rows are valid as they are; their live
    # width, 1, is written with the others')
    stay = (widths == 1) & (_first_cost(batch, tables) >= tables.dead)
    windows = widths.add_(LOOKAHEAD).clamp_(max=N1).masked_fill_(stay, 0)
    counts = torch.bincount(windows, minlength=N1 + 1)
    counts[0] = 0
    if int(counts.sum()) == 0:
        groups = []
    else:
        groups = _split(counts, _GROUP_CELLS // K)
        groups[-1] = (0, groups[-1][1])  # (windows > 0: the pairs left out stay out)
    again = []
    for low, width in groups:
        # in memory order: the gathers and writes walk the rows forward
        inside = windows > low if width == groups[0][1] else (windows > low) & (windows <= width)
        pos = inside.nonzero()[:, 0]
        stuck = _advance_pairs(batch, pos, width, tables, windows.index_select(0, pos))
        if stuck is not None:
            again.append(pos.masked_select(stuck))
    if again:  # pairs whose live band reached their window's last column: those on every column
        pos = torch.cat(again)
        if pos.numel():
            _advance_pairs(batch, pos, N1, tables, windows.index_select(0, pos))
    # the new live widths, 1 + the last column below `dead` in any row of the pair (a pair without: 1)
    batch.out[:, -1].index_copy_(0, batch.row_ids.view(-1),
                                 _encode_width(batch.live.add_(1))[:, None].expand(-1, K).reshape(-1))
    return new_rows, new_start


def defined_rows(rows: Tensor) -> Tensor:
    """``rows`` with every cell outside the windows of (R) set to ``BIG``: rows that an update reading whole rows
    may take (the few-cells update, a traced step), e.g. a few streams taken from a large batch. Valid rows for every
    update and rule (each cell set is ``>= dead``: (E), (F), (W) hold); the starts need nothing (those of cells
    ``>= dead`` are never read). Rows that record no live width (window or SPRING rows too) come back unchanged.

    Returns:
        A new tensor (``rows`` is not modified).

    Shape:
        rows: (*B, N + 1) -> the same.
    """
    N1 = rows.shape[-1]
    window = (_row_widths(rows[..., -1:], N1) + LOOKAHEAD).clamp_(max=N1)
    columns = torch.arange(N1, device=rows.device)
    return rows.masked_fill((columns >= window) & (columns < N1 - 1), BIG)


def _first_cost(batch: _Batch, tables: StaggeredTables) -> Tensor:
    """The local cost ``d(t, 1)`` of each advancing pair (the operations of :func:`_advance_pairs`: the same value).

    Shape:
        -> (S M,).
    """
    D, _, M, _, N1 = tables.reference.shape
    diff = tables.reference.view(D, M, N1)[..., 0].unsqueeze(1) - batch.sample.unsqueeze(-1)  # (D, S, M)
    return torch.mul(diff, diff, out=diff).sum(0).add_(tables.pad_cost.view(M, N1)[:, 0]).view(-1)


def _new_rows(rows: Tensor, start: Tensor, streams: Tensor | None, forget: Tensor | None,
              windows_only: bool) -> tuple[Tensor, Tensor]:
    """The tensors :func:`staggered_advance` writes into: a copy of the inputs, or (every stream advanced or
    forgotten but a few) new rows with those few streams' rows copied.

    ``windows_only`` (live widths kept): the new rows are uninitialised but for the read region of a row without a
    live column, columns ``[0, 1 + LOOKAHEAD)`` (``BIG``), and the trailing column (no live width): what the
    forgotten rows and the pairs that stay need, (R); the advanced pairs' groups write the rest of theirs. Else
    every cell is defined (``BIG``, start offsets 0), as every column is read.
    """
    B = rows.shape[0]
    if streams is not None and forget is None:
        return rows.clone(), start.clone()
    if windows_only:
        new_rows, new_start = _empty_like(rows), _empty_like(start)
        new_rows[..., : 1 + LOOKAHEAD].fill_(BIG)
        new_rows[..., -1].fill_(NO_LIVE_COLUMN)
    else:  # (the advanced rows' trailing columns are written after their update)
        new_rows, new_start = torch.full_like(rows, BIG), torch.zeros_like(start)
    if streams is not None:  # the streams neither advanced nor forgotten keep their rows
        kept = (~forget).index_fill_(0, streams, False).nonzero()[:, 0]
        if kept.numel():
            new_rows.view(B, -1).index_copy_(0, kept, rows.view(B, -1).index_select(0, kept))
            new_start.view(B, -1).index_copy_(0, kept, start.view(B, -1).index_select(0, kept))
    return new_rows, new_start


#: the uninitialised new rows (a test poisons them through this name)
_empty_like = torch.empty_like


def _advance_pairs(batch: _Batch, pos: Tensor, width: int, tables: StaggeredTables,
                   read: Tensor | None) -> Tensor | None:
    """Advance the advancing pairs at positions ``pos`` on their first ``width`` columns into ``batch.out``.

    ``read``: the end of each pair's read region (its window), the columns from there on read as ``BIG`` (they
    are undefined, (R)); the new rows are ``BIG`` on the ``LOOKAHEAD`` columns past ``width``, where the next
    windows may reach. None: full rows, every column defined.

    Returns:
        Where a row of the pair is live on its last column (the band may go on beyond the window), None when
        ``width`` spans the row or no live width is kept.

    Shape:
        pos, read: (P,) -> (P,) bool.
    """
    D, _, M, _, N1 = tables.reference.shape
    P, K = pos.shape[0], batch.row_ids.shape[1]
    rid = batch.row_ids.index_select(0, pos).view(-1)
    stream, model = torch.div(pos, M, rounding_mode="floor"), torch.remainder(pos, M)
    # local costs of the pairs' samples on their models (the layout of staggered_update: the same rounding)
    diff = tables.reference.view(D, M, N1)[..., :width].index_select(1, model) - batch.sample.index_select(
        1, stream)[..., None]  # (D, P, W)
    d = torch.mul(diff, diff, out=diff).sum(0).add_(tables.pad_cost.view(M, N1)[:, :width].index_select(0, model))
    d = d.unsqueeze(1)
    c = d.cumsum(-1)
    x = batch.rows[:, :width].index_select(0, rid).view(P, K, width)
    if read is not None:
        x.masked_fill_(batch.columns[:width] >= read.view(P, 1, 1), BIG)
    if batch.restart is not None:  # restarted rows: empty (BIG) before the sample (only those rows written)
        x.view(-1, width).index_fill_(0, batch.restart.index_select(0, stream).view(-1).nonzero()[:, 0], BIG)
    new, new_s = _advance_rows(x, batch.start[:, :width].index_select(0, rid).view(P, K, width), d, c,
                               batch.first.index_select(0, stream))
    batch.out[:, :width].index_copy_(0, rid, new.view(-1, width))
    batch.out_start[:, :width].index_copy_(0, rid, new_s.view(-1, width))
    if read is not None and width < N1:
        batch.out[:, width : width + LOOKAHEAD].index_fill_(0, rid, BIG)
    if tables.dead is None:
        return None
    last = _last_live(new, batch.at[:width], tables.dead)  # (P,)
    batch.live.index_copy_(0, pos, last)
    return None if width == N1 else last >= width  # live on the window's last column
