"""Onset detection inside the predictor: streaming DTW rows per model, the paper's rule every ``every`` samples.

Hard DTW (``onset="dtw"``) applies the ``r1``/``r2``/``r3`` rule to the windowed DTW's last row (exact with
``onset_rows="staggered"`` or ``"window"``) or to SPRING's row (``"spring"``); the lowest-cost valid match
over models wins. Rows are not advanced inside a motion: when it ends they are reset (staggered, SPRING)
or masked by ``min_start`` (window), so every later match starts after the motion.
Soft-DTW (``onset="soft_dtw"``) takes the model of lowest soft cost, accepts it when that cost is below
``r3``, and reports the Gibbs-expected start: a fractional onset through which gradients reach ``gamma``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from torchmotion.functional.staggered_dtw import (
    NO_LIVE_COLUMN,
    StaggeredTables,
    _many,
    staggered_advance,
    staggered_match,
    staggered_tables,
    staggered_update,
    start_dtype,
)
from torchmotion.functional.streaming_dtw import (
    BIG,
    soft_streaming_dtw_onset,
    spring_match,
    spring_update,
    streaming_dtw_match,
    streaming_dtw_update,
)
from torchmotion.online.config import OnlineConfig
from torchmotion.online.tables import ModelTables

__all__ = ["OnsetDecision", "init_rows", "update_rows", "advance_idle_rows", "reset_rows", "detect_onset"]


class OnsetDecision(NamedTuple):
    """Per stream: ``detected`` (B,) bool, ``start`` in count units (B,) float64 (an absolute index: see
    ``PredictorState.onset``), ``model`` (B,) long, ``cost`` (B,)."""

    detected: Tensor
    start: Tensor
    model: Tensor
    cost: Tensor


#: staggered-row constants per database and rule, built on first use (see :func:`_staggered`)
_STAGGERED: dict[tuple, tuple[Tensor, int, StaggeredTables | None, Tensor]] = {}


def _staggered(tables: ModelTables, config: OnlineConfig) -> tuple[StaggeredTables | None, Tensor]:
    """The :class:`StaggeredTables` of ``tables`` under ``config`` (None where the fused rule does not apply), and
    ``r3`` as a 0-dim tensor of the rows' dtype.

    Cached: they depend only on the database's references and the window rule, and rebuilding them costs more
    than the row update. The entry is rebuilt when the reference buffer is replaced or changed in place.
    """
    ref = tables._buffers["reference"]  # without nn.Module.__getattr__ (0.7 us; this runs twice a sample)
    # the fields r1, r2, r3 derive from (cheaper than the properties: this runs twice a sample)
    key = (id(tables), config.window, config.every, config.r1_fraction, config.r2_fraction, config.q_deg,
           config.q_spread,
           tables.n_joints, torch.get_default_dtype())
    hit = _STAGGERED.get(key)
    # (the version counter is data to torch.compile: checked in eager only)
    if hit is not None and hit[0] is ref and (torch.compiler.is_compiling() or hit[1] == ref._version):
        return hit[2], hit[3]
    if len(_STAGGERED) > 64:
        _STAGGERED.clear()
    r3 = config.r3(tables.n_joints, tables.joint_spread)
    with torch.no_grad():
        fused = staggered_tables(ref.detach(), tables.reference_mask, config.window, config.every, config.r1,
                                 config.r2, r3)
    if not 1 <= fused.first_end < ref.shape[1]:
        fused = None  # no admissible end (r2 >= N - 1) or every end admissible (r2 < 0): the generic rule
    r3_tensor = torch.tensor(r3, dtype=ref.dtype, device=ref.device)
    _STAGGERED[key] = (ref, ref._version, fused, r3_tensor)
    return fused, r3_tensor


def init_rows(tables: ModelTables, config: OnlineConfig, batch: int) -> tuple[Tensor, Tensor]:
    """Empty DP rows (``BIG``) for ``batch`` streams: ``(rows, row_start)``.

    Staggered rows have one column more than the references, never on a path (the right neighbour of the
    last reference sample for the local-minimum test; it records that no column is live yet), and their starts are
    offsets from each row's restart (see :mod:`torchmotion.functional.staggered_dtw`).
    """
    M, N = tables.reference.shape[:2]
    dtype, device = tables.reference.dtype, tables.reference.device
    if config.onset_rows == "window":
        rows = torch.full((batch, M, config.window, N), BIG, dtype=dtype, device=device)
        return rows, torch.zeros(batch, 0, dtype=torch.long, device=device)
    if config.onset_rows == "spring":
        shape = (batch, M, N)
        return torch.full(shape, BIG, dtype=dtype, device=device), torch.zeros(shape, dtype=torch.long, device=device)
    shape = (batch, M, config.window // config.every, N + 1)
    rows = torch.full(shape, BIG, dtype=dtype, device=device)
    rows[..., -1] = NO_LIVE_COLUMN
    # offsets below X: uint8, an eighth of int64 starts' row traffic
    return rows, torch.zeros(shape, dtype=start_dtype(config.window), device=device)


def reset_rows(config: OnlineConfig, rows: Tensor, row_start: Tensor, which: Tensor,
               owned: bool = False) -> tuple[Tensor, Tensor]:
    """Forget every path of the streams in ``which`` (at the end of a motion).

    The starts need no reset: the next update gives every cell of an empty row the new sample's index.
    ``owned``: ``rows`` is a tensor the caller made in this step (not the state it was given), so the many-streams
    reset fills those few rows in place instead of copying every row first (the same values, one copy less).
    """
    if config.onset_rows == "window":
        return rows, row_start  # masked by min_start instead
    if _many(rows.numel()):  # a copy and a few rows
        fill = rows.index_fill_ if owned else rows.index_fill
        which = which.nonzero()[:, 0]
        rows = fill(0, which, BIG)
        if config.onset_rows == "staggered":  # no live column (the large-batch update then reads few)
            rows[..., -1:].index_fill_(0, which, NO_LIVE_COLUMN)
        return rows, row_start
    return torch.where(which.view(-1, *([1] * (rows.dim() - 1))), BIG, rows), row_start


def update_rows(
    tables: ModelTables, config: OnlineConfig, rows: Tensor, row_start: Tensor, sample: Tensor, index: Tensor,
    update: Tensor | None, gamma: Tensor | None,
) -> tuple[Tensor, Tensor]:
    """Advance the rows of the streams in ``update`` (all when None) by their new sample (index in count units)."""
    if config.onset_rows == "window":
        rows = streaming_dtw_update(rows, sample, tables.reference, torch.remainder(index, config.window),
                                    tables.reference_mask, gamma if config.onset == "soft_dtw" else None, update)
        return rows, row_start
    if config.onset_rows == "staggered":
        fused = _staggered(tables, config)[0]
        if fused is not None:
            return staggered_update(rows, row_start, sample, index, fused, update)
        # row k restarts before each sample index i with i % X == k * every
        rows, offset = rows[..., :-1], row_start[..., :-1]
        K = rows.shape[-2]
        phase = torch.remainder(index, config.window)
        restart = torch.remainder(phase, config.every) == 0
        if update is not None:
            restart = restart & update
        k = torch.arange(K, device=rows.device)
        hit = (k == torch.div(phase, config.every, rounding_mode="floor")[:, None]) & restart[:, None]  # (B, K)
        rows = torch.where(hit[:, None, :, None], BIG, rows)
        # absolute starts: offsets from each row's last restart (index - ((index - k every) mod X))
        restarted = index[:, None] - torch.remainder(phase[:, None] - k * config.every, config.window)  # (B, K)
        restarted = restarted[:, None, :, None]
        rows, start = spring_update(rows, offset.long() + restarted, sample, tables.reference, index,
                                    tables.reference_mask, update)
        offset = start - restarted  # (skipped streams: their offsets back)
        trailing = torch.full_like(rows[..., :1], BIG)  # the fused rows' layout (one never-on-a-path column)
        return torch.cat([rows, trailing], -1), torch.cat([offset, offset[..., :1]], -1).to(row_start.dtype)
    return spring_update(rows, row_start, sample, tables.reference, index, tables.reference_mask, update)


def advance_idle_rows(
    tables: ModelTables, config: OnlineConfig, rows: Tensor, row_start: Tensor, sample: Tensor, index: Tensor,
    idle: Tensor, few: Tensor | None, gamma: Tensor | None, inside: Tensor | None = None,
) -> tuple[Tensor, Tensor, bool]:
    """The predictor's onset rows after a sample: those of the ``idle`` streams advanced, the others kept.

    Args:
        idle: the streams whose rows advance (B,) bool (those not inside a motion, with a valid sample).
        few: the indices of the idle streams when they are few enough to be updated alone (the predictor's
            choice), None: every stream's rows are updated, masked by ``idle`` unless all are idle. (Many staggered
            streams: new rows with only the idle streams' live columns advanced, either way; see ``inside``.)
        inside: the streams inside a motion (B,) bool, or None. Nothing reads their rows before :func:`reset_rows`
            empties them at the motion's end, so many staggered streams get them back empty right away: the new
            rows are then written once (empty, then the idle streams' live columns; the rows of idle streams with
            a skipped sample copied) instead of copied whole.

    Returns:
        ``(rows, row_start, owned)``: ``owned`` when ``rows`` is a tensor made here (never the caller's), which
        :func:`reset_rows` may then fill in place.

    Shape:
        rows, row_start: as :func:`init_rows`; sample: (B, D); index, idle, inside: (B,); few: (S,) long.
    """
    fused = _staggered(tables, config)[0] if config.onset_rows == "staggered" else None
    if fused is not None and _many(rows.numel()):  # new rows in one copy, only the idle streams' live columns read
        if few is None:
            few = None if bool(idle.all()) else idle.nonzero()[:, 0]
        if few is not None:
            sample, index = sample.index_select(0, few), index.index_select(0, few)
        return (*staggered_advance(rows, row_start, sample, index, fused, few, inside), True)
    if few is None:
        rows, row_start = update_rows(tables, config, rows, row_start, sample, index,
                                      None if bool(idle.all()) else idle, gamma)
        return rows, row_start, False
    # only the idle streams' rows (identical results, work in proportion)
    r_few, s_few = update_rows(tables, config, rows.index_select(0, few), row_start.index_select(0, few),
                               sample.index_select(0, few), index.index_select(0, few), None, gamma)
    return rows.index_copy(0, few, r_few), row_start.index_copy(0, few, s_few), True


def _detect_few(rows: Tensor, row_start: Tensor, count: Tensor, min_start: Tensor, few: Tensor,
                fused: StaggeredTables, r3: Tensor) -> OnsetDecision:
    """The staggered rule on the streams ``few`` only; the others are not detected (cost ``BIG``)."""
    B = count.shape[0]
    real = {"dtype": rows.dtype, "device": rows.device}
    if few.numel() == 0:
        return OnsetDecision(torch.zeros(B, dtype=torch.bool, device=count.device),
                             torch.zeros(B, dtype=torch.float64, device=count.device),
                             torch.zeros(B, dtype=torch.long, device=count.device), torch.full((B,), BIG, **real))
    best, start, model = staggered_match(rows, row_start, count, min_start, fused, few, live=True)
    found = best < r3
    detected = torch.zeros(B, dtype=torch.bool, device=count.device).index_copy_(0, few, found)
    cost = torch.full((B,), BIG, **real).index_copy_(0, few, torch.where(found, best, fused.big))
    start_all = torch.zeros(B, dtype=torch.float64, device=count.device).index_copy_(0, few, start.double())
    model_all = torch.zeros(B, dtype=torch.long, device=count.device).index_copy_(0, few, model)
    return OnsetDecision(detected, start_all, model_all, cost)


def detect_onset(
    tables: ModelTables, config: OnlineConfig, rows: Tensor, row_start: Tensor, count: Tensor,
    min_start: Tensor, check: Tensor, gamma: Tensor | None,
) -> OnsetDecision:
    """Apply the onset rule to the streams in ``check`` (``count`` valid samples consumed).

    ``start``, ``model`` and ``cost`` are those of the best candidate where ``detected``; elsewhere the cost is
    ``BIG`` when no candidate passes the rule (with many staggered streams, also for the streams outside
    ``check``: only those in ``check`` are evaluated).
    """
    r3 = config.r3(tables.n_joints, tables.joint_spread)
    if config.onset == "soft_dtw":
        match = soft_streaming_dtw_onset(rows, count, gamma, config.r1, config.r2, min_start)
    elif config.onset_rows == "window":
        match = streaming_dtw_match(rows, count, config.r1, config.r2, r3, min_start)
    elif config.onset_rows == "staggered":
        fused, r3_tensor = _staggered(tables, config)
        if fused is not None:
            many = _many(rows.numel())
            if many:
                few = check.nonzero()[:, 0]
                if few.numel() < check.numel():  # many streams, not all of them due: evaluate only those
                    return _detect_few(rows, row_start, count, min_start, few, fused, r3_tensor)
            # (many streams: their rows record live widths, the columns past them hold no match)
            best_cost, start, model = staggered_match(rows, row_start, count, min_start, fused, live=many)
            found = best_cost < r3_tensor
            return OnsetDecision(check & found, start.double(), model, torch.where(found, best_cost, fused.big))
        rows, row_start = rows[..., :-1], row_start[..., :-1]
        # the row restarted at sample index count - X holds exactly the paths starting in the window
        k = torch.div(torch.remainder(count, config.window), config.every, rounding_mode="floor")
        pick = k.view(-1, 1, 1, 1).expand(rows.shape[0], rows.shape[1], 1, rows.shape[-1])
        # that row's starts are offsets from its restart, count - X (every dividing count, as the rule runs)
        q = torch.remainder(count, config.every)
        restarted = count - torch.where(q == 0, config.window, q)
        row = rows.gather(2, pick)[:, :, 0]
        start = row_start.gather(2, pick)[:, :, 0].long() + restarted[:, None, None]
        match = spring_match(row, start, count - 1, config.window, config.r1, config.r2, r3, min_start)
    else:
        match = spring_match(rows, row_start, count - 1, config.window, config.r1, config.r2, r3, min_start)
    cost = torch.where(match.found, match.cost, torch.full_like(match.cost, BIG))
    best_cost, model = cost.min(-1)
    start = match.start.gather(-1, model[:, None])[:, 0].double()
    detected = check & (best_cost < r3)
    return OnsetDecision(detected, start, model, best_cost)
