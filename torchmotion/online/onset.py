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

__all__ = ["OnsetDecision", "init_rows", "update_rows", "reset_rows", "detect_onset"]


class OnsetDecision(NamedTuple):
    """Per stream: ``detected`` (B,) bool, ``start`` in count units (B,) (float), ``model`` (B,) long, ``cost`` (B,)."""

    detected: Tensor
    start: Tensor
    model: Tensor
    cost: Tensor


def init_rows(tables: ModelTables, config: OnlineConfig, batch: int) -> tuple[Tensor, Tensor]:
    """Empty DP rows (``BIG``) for ``batch`` streams: ``(rows, row_start)``."""
    M, N = tables.reference.shape[:2]
    dtype, device = tables.reference.dtype, tables.reference.device
    if config.onset_rows == "window":
        rows = torch.full((batch, M, config.window, N), BIG, dtype=dtype, device=device)
        return rows, torch.zeros(batch, 0, dtype=torch.long, device=device)
    shape = (batch, M, N) if config.onset_rows == "spring" else (batch, M, config.window // config.every, N)
    return torch.full(shape, BIG, dtype=dtype, device=device), torch.zeros(shape, dtype=torch.long, device=device)


def reset_rows(config: OnlineConfig, rows: Tensor, row_start: Tensor, which: Tensor) -> tuple[Tensor, Tensor]:
    """Forget every path of the streams in ``which`` (at the end of a motion)."""
    if config.onset_rows == "window":
        return rows, row_start  # masked by min_start instead
    keep = which.view(-1, *([1] * (rows.dim() - 1)))
    return torch.where(keep, torch.full_like(rows, BIG), rows), row_start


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
        # row k restarts before each sample index i with i % X == k * every
        K = rows.shape[-2]
        phase = torch.remainder(index, config.window)
        restart = torch.remainder(phase, config.every) == 0
        if update is not None:
            restart = restart & update
        k = torch.div(phase, config.every, rounding_mode="floor")
        hit = (torch.arange(K, device=rows.device) == k[:, None]) & restart[:, None]  # (B, K)
        rows = torch.where(hit[:, None, :, None], BIG, rows)
    return spring_update(rows, row_start, sample, tables.reference, index, tables.reference_mask, update)


def detect_onset(
    tables: ModelTables, config: OnlineConfig, rows: Tensor, row_start: Tensor, count: Tensor,
    min_start: Tensor, check: Tensor, gamma: Tensor | None,
) -> OnsetDecision:
    """Apply the onset rule to the streams in ``check`` (``count`` valid samples consumed)."""
    r3 = config.r3(tables.n_joints)
    if config.onset == "soft_dtw":
        match = soft_streaming_dtw_onset(rows, count, gamma, config.r1, config.r2, min_start)
    elif config.onset_rows == "window":
        match = streaming_dtw_match(rows, count, config.r1, config.r2, r3, min_start)
    elif config.onset_rows == "staggered":
        # the row restarted at sample index count - X holds exactly the paths starting in the window
        k = torch.div(torch.remainder(count, config.window), config.every, rounding_mode="floor")
        pick = k.view(-1, 1, 1, 1).expand(rows.shape[0], rows.shape[1], 1, rows.shape[-1])
        row, start = rows.gather(2, pick)[:, :, 0], row_start.gather(2, pick)[:, :, 0]
        match = spring_match(row, start, count - 1, config.window, config.r1, config.r2, r3, min_start)
    else:
        match = spring_match(rows, row_start, count - 1, config.window, config.r1, config.r2, r3, min_start)
    cost = torch.where(match.found, match.cost, torch.full_like(match.cost, BIG))
    best_cost, model = cost.min(-1)
    start = match.start.gather(-1, model[:, None])[:, 0].to(rows.dtype)
    detected = check & (best_cost < r3)
    return OnsetDecision(detected, start, model, best_cost)
