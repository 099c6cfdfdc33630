"""Hard DTW solved one grid row at a time (all columns of a row, and all batch members, at once).

For the symmetric patterns the row recurrence has a horizontal dependency,

.. math::  D(i, j) = \\min\\big(c_j,\\; D(i, j-1) + d(i, j)\\big),
           \\quad c_j = \\min\\big(D(i-1, j-1) + w\\,d(i, j),\\; D(i-1, j) + d(i, j)\\big)

which unrolls to :math:`D(i, j) = S_j + \\min_{k \\le j}(c_k - S_k)` with :math:`S_j = \\sum_{l \\le j} d(i, l)`:
a ``cumsum`` and a ``cummin``. ``cummin`` also returns the arg-min column, which is how the start of the
optimal path is carried along without a backtracking pass. The asymmetric pattern
(:math:`D(i, j) = d(i, j) + \\min(D(i-1, j), D(i-1, j-1), D(i-1, j-2))`) has no horizontal step at all.

Everything here works on the internal ``(rows, cols, B)`` layout of :mod:`._dtw_common`; ``begin`` and
``track`` are in row/col terms: ``begin`` is ``None``, ``"rows"`` (``D(i, 0) = d(i, 0)``) or ``"cols"``
(``D(0, j) = d(0, j)``).
"""

from __future__ import annotations

import torch

from ._dtw_common import local_cost_rows

#: Batch members processed together: keeps one row (cols x chunk) around 32k numbers, i.e. in L2 cache.
_ROW_NUMBERS = 32768


def hard_rows(
    rows_seq: torch.Tensor,
    cols_seq: torch.Tensor,
    step_pattern: str,
    begin: str | None,
    track_starts: bool,
):
    """Accumulated cost of every cell, plus the start index of the best path into the end lines.

    Args:
        rows_seq: ``(R, D, B)`` sequence along the rows.
        cols_seq: ``(C, D, B)`` sequence along the columns.
        step_pattern: ``"symmetric2"``, ``"symmetric1"`` or ``"asymmetric"``.
        begin: ``None``, ``"rows"`` or ``"cols"`` (see module docstring).
        track_starts: also return where the optimal path into each end-line cell starts (the row
            index of its start cell for ``begin="rows"``, the column index for ``begin="cols"``).

    Returns:
        ``(acc (R, C, B), starts_last_col (R, B) | None, starts_last_row (C, B) | None)``.
    """
    R, C, B = rows_seq.shape[0], cols_seq.shape[0], rows_seq.shape[-1]
    acc = torch.empty(R, C, B, dtype=rows_seq.dtype, device=rows_seq.device)
    track_starts = track_starts and begin is not None
    st_col = torch.zeros(R, B, dtype=torch.long, device=rows_seq.device) if track_starts else None
    st_row = torch.zeros(C, B, dtype=torch.long, device=rows_seq.device) if track_starts else None
    chunk = max(1, _ROW_NUMBERS // max(C, 1))
    for b0 in range(0, B, chunk):
        b1 = min(B, b0 + chunk)
        kernel = _symmetric_chunk if step_pattern != "asymmetric" else _asymmetric_chunk
        last_row_starts = kernel(
            rows_seq[..., b0:b1],
            cols_seq[..., b0:b1],
            acc[..., b0:b1],
            2.0 if step_pattern == "symmetric2" else 1.0,
            step_pattern == "symmetric1",
            begin,
            None if st_col is None else st_col[:, b0:b1],
        )
        if st_row is not None:
            st_row[:, b0:b1] = last_row_starts
    return acc, st_col, st_row


def _symmetric_chunk(rs, cs, acc, w_diag, d_outside, begin, st_col):
    R, C = rs.shape[0], cs.shape[0]
    d = torch.empty(C, rs.shape[-1], dtype=rs.dtype, device=rs.device)
    cand = torch.empty_like(d)
    vert = torch.empty_like(d[1:])
    S = torch.empty_like(d)
    idx = torch.empty(d.shape, dtype=torch.long, device=d.device)
    track = st_col is not None
    st = None
    if track:
        col_index = torch.arange(C, device=d.device).unsqueeze(-1).expand_as(d)
        st_cand = torch.empty(d.shape, dtype=torch.long, device=d.device)
    for i in range(R):
        local_cost_rows(rs[i], cs, out=d)
        out = acc[i]
        if i == 0:
            if begin == "cols":
                out.copy_(d)
                if track:
                    st = col_index.clone()
            else:  # only (0, 0) starts: the first row fills by horizontal steps
                torch.cumsum(d, 0, out=out)
                if track:
                    st = torch.zeros_like(idx)
            if track:
                st_col[0] = st[-1]
            continue
        prev = acc[i - 1]
        if d_outside:  # symmetric1: d(i, j) + min(D(i-1, j-1), D(i-1, j))
            torch.minimum(prev[:-1], prev[1:], out=cand[1:])
            cand[1:] += d[1:]
        else:  # symmetric2: min(D(i-1, j-1) + 2 d, D(i-1, j) + d)
            torch.add(prev[:-1], d[1:], alpha=w_diag, out=cand[1:])
            torch.add(prev[1:], d[1:], out=vert)
            if track:
                diag_wins = cand[1:] <= vert
            torch.minimum(cand[1:], vert, out=cand[1:])
        if begin == "rows":
            cand[0] = d[0]
        else:
            torch.add(prev[0], d[0], out=cand[0])
        torch.cumsum(d, 0, out=S)
        cand -= S
        torch.cummin(cand, 0, out=(out, idx))
        out += S
        if track:
            if d_outside:
                diag_wins = prev[:-1] <= prev[1:]
            torch.where(diag_wins, st[:-1], st[1:], out=st_cand[1:])
            st_cand[0] = i if begin == "rows" else st[0]
            st = torch.gather(st_cand, 0, idx)
            st_col[i] = st[-1]
    return st


def _asymmetric_chunk(rs, cs, acc, w_diag, d_outside, begin, st_col):
    R, C = rs.shape[0], cs.shape[0]
    inf = float("inf")
    d = torch.empty(C, rs.shape[-1], dtype=rs.dtype, device=rs.device)
    best = torch.empty_like(d)
    track = st_col is not None
    st = None
    if track:
        col_index = torch.arange(C, device=d.device).unsqueeze(-1).expand_as(d)
        choice = torch.empty(d.shape, dtype=torch.long, device=d.device)
    for i in range(R):
        local_cost_rows(rs[i], cs, out=d)
        out = acc[i]
        if i == 0:
            out.copy_(d)
            if begin != "cols":
                out[1:] = inf
            if track:
                st = col_index.clone() if begin == "cols" else torch.zeros(d.shape, dtype=torch.long, device=d.device)
                st_col[0] = st[-1]
            continue
        prev = acc[i - 1]
        best.copy_(prev)  # from (i-1, j)
        if track:
            choice.copy_(col_index)
        if C > 1:
            if track:
                better = prev[:-1] < best[1:]
                choice[1:] = torch.where(better, col_index[:-1], choice[1:])
            torch.minimum(best[1:], prev[:-1], out=best[1:])  # from (i-1, j-1)
        if C > 2:
            if track:
                better = prev[:-2] < best[2:]
                choice[2:] = torch.where(better, col_index[:-2], choice[2:])
            torch.minimum(best[2:], prev[:-2], out=best[2:])  # from (i-1, j-2)
        torch.add(best, d, out=out)
        if begin == "rows":
            out[0] = d[0]
        if track:
            st = torch.gather(st, 0, choice)
            if begin == "rows":
                st[0] = i
            st_col[i] = st[-1]
    return st
