"""Hard DTW solved one anti-diagonal at a time (no scans: every cell of a diagonal is independent).

Cell ``(i, j)`` lies on diagonal ``k = i + j``; its predecessors lie on diagonals ``k-1``, ``k-2`` (and
``k-3`` for the asymmetric ``(i-1, j-2)`` step), so a diagonal is a handful of element-wise ops on
strided views of the accumulated matrix. This beats the row solver for big batches, where the row
solver's ``cummin`` scan dominates; for a single pair the row solver's fewer, longer ops win.

Each diagonal lives in a rotating buffer indexed by the query index ``i`` (so a cell's predecessors
are contiguous slices of the previous buffers); the buffers start at ``+inf`` and only in-grid cells
are ever written, so out-of-grid predecessors read ``+inf`` without masks.
"""

from __future__ import annotations

import torch



def hard_diagonals(query: torch.Tensor, reference: torch.Tensor, step_pattern: str, begin: str | None,
                   track_starts: bool, keep_accumulated: bool = True, lines: tuple[bool, bool] = (True, True)):
    """Accumulated cost along the end lines (and everywhere if asked), with the starts of the best paths.

    Args:
        query: ``(Tq, D, B)`` (rows), reference: ``(Tr, D, B)`` (columns).
        step_pattern: ``"symmetric2"``, ``"symmetric1"`` or ``"asymmetric"``.
        begin: ``None``, ``"query"`` (start cells ``(i, 0)``) or ``"reference"`` (start cells ``(0, j)``).
        track_starts: also propagate the start index (along the begin axis) of the best path.
        keep_accumulated: materialise the whole ``(Tq, Tr, B)`` matrix (else only the end lines).
        lines: which end lines to record, ``(last_col, last_row)``; the corner cell always is (it ends
            the last row, whose other cells are left unset when ``last_row`` is not asked for).

    Returns:
        ``(acc (Tq, Tr, B) or None, last_col (Tq, B), last_row (Tr, B), starts_last_col (Tq, B) or None,
        starts_last_row (Tr, B) or None)``.
    """
    Tq, Tr, B = query.shape[0], reference.shape[0], query.shape[-1]
    dev, dt = query.device, query.dtype
    n_buf = 4 if step_pattern == "asymmetric" else 3
    # buf[k % n_buf][i + 1] holds D(i, k - i); index 0 is the i = -1 padding (always +inf)
    buf = list(torch.full((n_buf, Tq + 1, B), float("inf"), dtype=dt, device=dev).unbind(0))
    track = track_starts and begin is not None
    sbuf = list(torch.zeros((n_buf, Tq + 1, B), dtype=torch.long, device=dev).unbind(0)) if track else None
    want_col, want_row = lines
    acc = torch.empty((Tq, Tr, B), dtype=dt, device=dev) if keep_accumulated else None
    last_col = torch.empty((Tq, B), dtype=dt, device=dev)
    last_row = torch.empty((Tr, B), dtype=dt, device=dev)
    st_col = torch.zeros((Tq, B), dtype=torch.long, device=dev) if track else None
    st_row = torch.zeros((Tr, B), dtype=torch.long, device=dev) if track else None
    rrev = reference.flip(0).contiguous()
    d = torch.empty(min(Tq, Tr) * B, dtype=dt, device=dev)
    tmp = torch.empty_like(d)
    tmp2 = torch.empty_like(d)
    if step_pattern == "asymmetric":  # dtw-python's order: (i-1, j), (i-1, j-1), (i-1, j-2)
        lags = ((1, -1), (2, -1), (3, -1))  # (diagonals back, index shift)
    else:  # (i-1, j-1), (i-1, j), (i, j-1)
        lags = ((2, -1), (1, -1), (1, 0))
    for k in range(Tq + Tr - 1):
        lo, hi = max(0, k - Tr + 1), min(k, Tq - 1)
        L = hi - lo + 1
        a = Tr - 1 - k + lo
        dk = _pair_cost(query[lo : hi + 1], rrev[a : a + L], d[: L * B].view(L, B))
        cur = buf[k % n_buf]
        out = cur[lo + 1 : hi + 2]
        preds = [buf[(k - back) % n_buf][lo + 1 + shift : hi + 2 + shift] for back, shift in lags]
        t1 = tmp[: L * B].view(L, B)
        t2 = tmp2[: L * B].view(L, B)
        if step_pattern == "symmetric2":
            torch.add(preds[0], dk, alpha=2.0, out=t1)
            torch.minimum(preds[1], preds[2], out=t2)
            t2 += dk
            if track:
                first = t1 <= t2
                second = preds[1] <= preds[2]
            torch.minimum(t1, t2, out=out)
        else:
            torch.minimum(preds[1], preds[2], out=t2)
            if track:
                first = preds[0] <= t2
                second = preds[1] <= preds[2]
            torch.minimum(preds[0], t2, out=t1)
            torch.add(t1, dk, out=out)
        if track:
            sp = [sbuf[(k - back) % n_buf][lo + 1 + shift : hi + 2 + shift] for back, shift in lags]
            scur = sbuf[k % n_buf][lo + 1 : hi + 2]
            torch.where(first, sp[0], torch.where(second, sp[1], sp[2]), out=scur)
        # start cells: the path may begin there, at the cost of the cell alone
        if k == 0:
            out.copy_(dk)
        elif begin == "query" and k <= Tq - 1:  # cell (k, 0) is the diagonal's last
            out[-1] = dk[-1]
            if track:
                scur[-1] = k
        elif begin == "reference" and k <= Tr - 1:  # cell (0, k) is the diagonal's first
            out[0] = dk[0]
            if track:
                scur[0] = k
        if keep_accumulated:  # cells (i, k - i): stride (Tr - 1) * B through the (Tq, Tr, B) matrix
            acc.as_strided((L, B), ((Tr - 1) * B, 1), acc.storage_offset() + (lo * Tr + k - lo) * B).copy_(out)
        if want_col and k >= Tr - 1:  # first cell is (lo, Tr - 1): last column
            last_col[lo] = out[0]
            if track:
                st_col[lo] = scur[0]
        if hi == Tq - 1 and (want_row or k == Tq + Tr - 2):  # last cell is (Tq - 1, k - Tq + 1): last row
            last_row[k - Tq + 1] = out[-1]
            if track:
                st_row[k - Tq + 1] = scur[-1]
    return acc, last_col, last_row, st_col, st_row


def _pair_cost(q: torch.Tensor, r: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """``sum_k (q[:, k] - r[:, k])^2`` for ``(L, D, B)`` slices, into ``out (L, B)``."""
    torch.sub(q[:, 0], r[:, 0], out=out)
    out.mul_(out)
    for k in range(1, q.shape[1]):
        diff = q[:, k] - r[:, k]
        out.addcmul_(diff, diff)
    return out
