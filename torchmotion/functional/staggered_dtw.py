"""Staggered SPRING rows: the windowed DTW's last row in ``X / every`` rows per model, fused for the predictor.

When the onset rule is applied every ``every`` samples and ``every`` divides ``X``, ``K = X / every`` SPRING rows
(:func:`~torchmotion.functional.streaming_dtw.spring_update`) restarted in turn -- row ``k`` emptied before each
sample index ``i`` with ``i % X = k every`` -- are exact: at an evaluation after ``c`` samples the row restarted at
``c - X`` holds exactly the paths that start in the window (see ``torchmotion.online.onset``).

Layout (``N + 1`` columns: a trailing one that never holds a path, the last real column's right neighbour):

* ``rows`` (B, M, K, N + 1): ``D(t, j)`` (for large batches, cells that cannot hold a live path may hold any larger
  cost, see below); the trailing column holds ``BIG`` (no live width known, as the few-cells update writes) or
  ``(2**20 - w) BIG`` with ``w`` the row's *live width*, written by the large-batch update.
* ``start`` (B, M, K, N + 1), any integer dtype: the start of each cell's best path as an **offset** from the row's
  last restart index. Every path of row ``k`` starts at or after that restart, and the row restarts every ``X``
  samples, so offsets lie in ``[0, X)`` (``uint8`` for ``X <= 256``) and never change once written: a path that
  starts at sample ``t`` has offset ``(t - k every) mod X``. The row read after ``c`` samples (``every`` dividing
  ``c``, as the rule runs) restarted at ``c - X``: its absolute starts are ``c - X + offset``. (Indices count the
  samples a stream consumed: a skipped sample does not advance them.)

Large batches (from ``streaming_dtw._MANY_CELLS`` cells) skip the columns where no path can cost less than
``dead = 1.1 r3``. Writing ``G`` for the generic rows (every column updated) and ``S`` for the stored ones, the
update keeps, for every cell,

    (E)  G < r3  =>  S = G, and the same start;       (F)  S >= min(G, dead);
    (W)  every column >= w - 1 of a row with live width w holds S >= dead.

The onset rule decides alike on ``S`` and ``G``: it only takes cells below ``r3`` (exact by (E)) and compares them
with their neighbours, which are exact or, by (E) and (F), at least ``r3`` in both. The update reads each row on
its first ``w + LOOKAHEAD`` columns only (its *window*; the whole row if that is longer). On the window it runs the
generic recurrence: a cell below ``r3`` is reached from predecessors below ``r3`` (costs only grow along a path),
exact by (E), while an arrival from a non-exact predecessor costs at least ``dead`` by (F) -- ``0.1 r3`` above any
cell it could change, far more than the rounding of the ``c_j + (A_k - c_k)`` form -- so (E) and (F) hold on the
window. Beyond the window the cells keep their stored values, ``>= dead`` by (W), or are set to ``BIG`` (where the new
rows start empty), so (F) holds; and when the window's last new cell costs at least ``dead`` the cells beyond it are
reached only horizontally from it or from stored cells ``>= dead`` (by (W)), so by (E) their generic costs are at
least ``r3``, and (E) holds. Rows whose last window cell is below ``dead`` are recomputed on every column. The new
live width of every row of a (stream, model) pair is ``2 +`` the last column below ``dead`` in any of the pair's rows
(``1``: none), which is (W). The rows of a pair share their local costs and (so) their live width: pairs are grouped
by window, and each group is advanced at once. A pair without a live column (width 1: every stored cell ``>= dead``)
whose new sample costs ``d(t, 1) >= dead`` on its model's first sample keeps none, and its rows are neither read nor
written: a new path costs at least ``d(t, 1)`` (costs only grow along the row) and every other one arrives from a
stored cell ``>= dead``, so its new cells are ``>= dead`` (F), which the stored (or ``BIG``) cells are too, and
its generic costs are at least ``r3`` (those before were, by (E)), so (E) holds; its width 1 is written (W).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from torchmotion.functional import streaming_dtw
from torchmotion.functional.streaming_dtw import BIG

__all__ = ["StaggeredTables", "staggered_tables", "staggered_update", "staggered_advance", "staggered_match",
           "start_dtype", "LOOKAHEAD", "NO_LIVE_COLUMN"]

#: columns read beyond a row's live width: a live band's front moves about a column a sample (at most two for
#: streams a little faster than the model); rows whose band moved further are recomputed on every column (at 1,000
#: paper-like streams: 0.4 times a step, 7 pairs, against 10k cells a step more with 4 columns)
LOOKAHEAD = 2


#: live widths are recorded below this many columns (see :func:`_encode_width`; longer rows update every column)
_CAP = 1 << 20

#: the trailing-column value of a row without a live column (live width 1): empty rows, forgotten rows
NO_LIVE_COLUMN = (_CAP - 1) * BIG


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
            can cost less (see the module docstring).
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


def staggered_advance(rows: Tensor, start: Tensor, sample: Tensor, index: Tensor, tables: StaggeredTables,
                      streams: Tensor | None = None, forget: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """The staggered update of many streams by live columns: new full-size rows, ``streams`` advanced.

    The rows of each (stream, model) pair are read on their window only (their live width plus :data:`LOOKAHEAD`
    columns; see the module docstring for why every cell below ``r3`` is then bit for bit the generic one): the
    pairs are grouped by window, each group gathered, advanced and written into the new rows; pairs without a live
    column whose new sample cannot start one are neither read nor written. Without ``tables.dead`` every column is
    updated.

    The new rows are a copy of ``rows`` unless ``forget`` is given or every stream advances: then they start empty
    (one write instead of a read and a write of every row), only the streams neither advanced nor forgotten are
    copied, and the advanced rows hold ``BIG`` past their windows, any cost ``>= dead`` being allowed there (the
    module docstring's (F) and (W); the generic costs there are at least ``r3``, so (E) holds).

    Args:
        rows, start: as :func:`staggered_update`.
        sample, index: the new sample and its index for each stream in ``streams``.
        streams: the streams that advance (indices, each once; increasing is fastest; None: all); the other
            streams' rows are copied.
        forget: the streams (not in ``streams``) whose rows nothing reads before they are emptied (the predictor's
            streams inside a motion, emptied by :func:`~torchmotion.online.onset.reset_rows` when it ends): their
            new rows are empty (``BIG`` on every column, the trailing one included: no live width recorded; start
            offsets 0) instead of copied. None: none.

    Returns:
        ``(rows, start)``: new tensors (the inputs are not modified).

    Shape:
        rows, start: (B, M, K, N + 1); sample: (S, D); index: (S,) long; streams: (S,) long (S = B when None);
        forget: (B,) bool.
    """
    B, M, K, N1 = rows.shape
    S = sample.shape[0]
    new_rows, new_start = _new_rows(rows, start, streams, forget)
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
                   torch.zeros(S * M, dtype=rows.dtype, device=device))
    if tables.dead is None:
        _advance_pairs(batch, torch.arange(S * M, device=device), N1, tables)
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
        stuck = _advance_pairs(batch, pos, width, tables)
        if stuck is not None:
            again.append(pos.masked_select(stuck))
    if again:  # pairs whose live band reached their window's last column: those on every column
        pos = torch.cat(again)
        if pos.numel():
            _advance_pairs(batch, pos, N1, tables)
    # the new live widths, 1 + the last column below `dead` in any row of the pair (a pair without: 1)
    batch.out[:, -1].index_copy_(0, batch.row_ids.view(-1),
                                 _encode_width(batch.live.add_(1))[:, None].expand(-1, K).reshape(-1))
    return new_rows, new_start


def _first_cost(batch: _Batch, tables: StaggeredTables) -> Tensor:
    """The local cost ``d(t, 1)`` of each advancing pair (the operations of :func:`_advance_pairs`: the same value).

    Shape:
        -> (S M,).
    """
    D, _, M, _, N1 = tables.reference.shape
    diff = tables.reference.view(D, M, N1)[..., 0].unsqueeze(1) - batch.sample.unsqueeze(-1)  # (D, S, M)
    return torch.mul(diff, diff, out=diff).sum(0).add_(tables.pad_cost.view(M, N1)[:, 0]).view(-1)


def _new_rows(rows: Tensor, start: Tensor, streams: Tensor | None, forget: Tensor | None) -> tuple[Tensor, Tensor]:
    """The tensors :func:`staggered_advance` writes into: a copy of the inputs, or (every stream advanced or
    forgotten but a few) empty rows with those few streams' rows copied."""
    B = rows.shape[0]
    if streams is not None and forget is None:
        return rows.clone(), start.clone()
    # (the advanced rows' trailing columns are written after their update; a forgotten row's BIG records no live
    # width: read, it would be updated on every column, exactly)
    new_rows = torch.full_like(rows, BIG)
    new_start = torch.zeros_like(start)
    if streams is not None:  # the streams neither advanced nor forgotten keep their rows
        kept = (~forget).index_fill_(0, streams, False).nonzero()[:, 0]
        if kept.numel():
            new_rows.view(B, -1).index_copy_(0, kept, rows.view(B, -1).index_select(0, kept))
            new_start.view(B, -1).index_copy_(0, kept, start.view(B, -1).index_select(0, kept))
    return new_rows, new_start


def _advance_pairs(batch: _Batch, pos: Tensor, width: int, tables: StaggeredTables) -> Tensor | None:
    """Advance the advancing pairs at positions ``pos`` on their first ``width`` columns into ``batch.out``.

    Returns:
        Where a row of the pair is live on its last column (the band may go on beyond the window), None when
        ``width`` spans the row or no live width is kept.

    Shape:
        pos: (P,) -> (P,) bool.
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
    if batch.restart is not None:  # restarted rows: empty (BIG) before the sample (only those rows written)
        x.view(-1, width).index_fill_(0, batch.restart.index_select(0, stream).view(-1).nonzero()[:, 0], BIG)
    new, new_s = _advance_rows(x, batch.start[:, :width].index_select(0, rid).view(P, K, width), d, c,
                               batch.first.index_select(0, stream))
    batch.out[:, :width].index_copy_(0, rid, new.view(-1, width))
    batch.out_start[:, :width].index_copy_(0, rid, new_s.view(-1, width))
    if tables.dead is None:
        return None
    last = _last_live(new, batch.at[:width], tables.dead)  # (P,)
    batch.live.index_copy_(0, pos, last)
    return None if width == N1 else last >= width  # live on the window's last column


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
            records none otherwise): the columns from ``w - 1`` on cost at least ``dead > r3`` and hold no match.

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
    if live:  # the last candidate end and its right neighbour below every row's live width
        trailing = rows[..., -1] if streams is None else rows[..., -1].index_select(0, streams)
        N = min(N, int(_row_widths(trailing, N + 1).max()) - 1)
        if N <= j0:  # no row live past the first admissible end: no candidate
            S = rows.shape[0] if streams is None else streams.shape[0]
            none = torch.zeros(S, dtype=torch.long, device=rows.device)
            return tables.big.expand(S), none, none
    n = N - j0
    if streams is None:
        B = rows.shape[0]
        phase = torch.remainder(count, tables.window)
        pick = tables.pick.index_select(0, phase)
        # columns j0 - 1 .. N of the picked row: each candidate end j0 .. N - 1 with both neighbours
        row = rows[..., j0 - 1 : N + 1].gather(2, pick.expand(B, M, 1, n + 2))
        cand_start = start[..., j0:N].gather(2, pick.expand(B, M, 1, n))
    else:  # only the picked rows of those streams are read
        B = streams.shape[0]
        count, min_start = count.index_select(0, streams), min_start.index_select(0, streams)
        phase = torch.remainder(count, tables.window)
        k = tables.pick.view(-1).index_select(0, phase)
        row = rows[streams, :, k, j0 - 1 : N + 1].unsqueeze(2)
        cand_start = start[streams, :, k, j0:N].unsqueeze(2)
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
