"""Soft-DTW forward and expected-alignment backward, one anti-diagonal at a time (no scans).

Used by the :class:`torch.autograd.Function` of :mod:`.soft_dtw`: along a row, the soft horizontal
recurrence needs a ``logcumsumexp`` (slow on the CPU, tens of ns per number); along an anti-diagonal every
cell is independent, so a diagonal costs a few element-wise ops. The backward first forms, in a few
whole-matrix ops, the probability ``pi`` that the Gibbs path into each cell came from each of its three
predecessors, then runs the linear recursion
``E(i, j) = tau(i, j) + E(i+1, j+1) pi_d(i+1, j+1) + E(i+1, j) pi_v(i+1, j) + E(i, j+1) pi_h(i, j+1)``
backwards over the diagonals.

Layout: ``(rows, cols, B)`` with the batch innermost; ``begin`` is ``None``, ``"rows"`` (start cells
``(i, 0)``) or ``"cols"`` (start cells ``(0, j)``), as in :mod:`._dtw_rows`.
"""

from __future__ import annotations

import torch


def _diag(T: torch.Tensor, i0: int, j0: int, L: int, pad: int) -> torch.Tensor:
    """View of cells ``(i0 + t, j0 - t)``, ``t < L``, of a padded ``(R + pad, C + pad, B)`` tensor."""
    C, B = T.shape[1], T.shape[2]
    return T.as_strided((L, B), ((C - 1) * B, 1), T.storage_offset() + ((i0 + pad) * C + j0 + pad) * B)


def padded_cost(d: torch.Tensor) -> torch.Tensor:
    """Local costs ``d (R, C, B)`` (any strides) copied into ``(R+1, C+1, B)`` with a leading pad row/col."""
    n_rows, n_cols, B = d.shape
    dp = torch.empty((n_rows + 1, n_cols + 1, B), dtype=d.dtype, device=d.device)
    dp[0] = 0.0
    dp[:, 0] = 0.0
    dp[1:, 1:] = d
    return dp


def soft_forward_diagonals(dp: torch.Tensor, gamma: float, sym2: bool, begin: str | None) -> torch.Tensor:
    """Soft accumulated cost, padded: ``P (R+1, C+1, B)`` with ``P[i+1, j+1] = R(i, j)``, +inf pad.

    ``dp`` is the padded local cost of :func:`padded_cost`.
    """
    n_rows, n_cols, B = dp.shape[0] - 1, dp.shape[1] - 1, dp.shape[2]
    P = torch.empty_like(dp)
    P[0] = float("inf")
    P[:, 0] = float("inf")
    neg_inv = -1.0 / gamma
    stack = torch.empty((3, min(n_rows, n_cols), B), dtype=dp.dtype, device=dp.device)
    total_buf = torch.empty((min(n_rows, n_cols), B), dtype=dp.dtype, device=dp.device)
    for k in range(n_rows + n_cols - 1):
        lo, hi = max(0, k - n_cols + 1), min(k, n_rows - 1)
        L = hi - lo + 1
        j0 = k - lo
        dk = _diag(dp, lo, j0, L, 1)
        out = _diag(P, lo, j0, L, 1)
        s = stack[:, :L]
        s0, s1, s2 = s.unbind(0)
        if sym2:
            torch.add(_diag(P, lo - 1, j0 - 1, L, 1), dk, alpha=2.0, out=s0)
            torch.add(_diag(P, lo - 1, j0, L, 1), dk, out=s1)
            torch.add(_diag(P, lo, j0 - 1, L, 1), dk, out=s2)
        else:
            s0.copy_(_diag(P, lo - 1, j0 - 1, L, 1))
            s1.copy_(_diag(P, lo - 1, j0, L, 1))
            s2.copy_(_diag(P, lo, j0 - 1, L, 1))
        # min_gamma = m - gamma log sum exp(-(s - m) / gamma), m the hard min (finite off the start cells)
        m = torch.minimum(s0, s1)
        torch.minimum(m, s2, out=m)
        s.sub_(m).mul_(neg_inv).exp_()
        total = torch.add(s0, s1, out=total_buf[:L])
        total.add_(s2).log_()
        torch.add(m, total, alpha=-gamma, out=out)
        if not sym2:
            out.add_(dk)
        if k == 0:
            out.copy_(dk)
        elif begin == "rows" and k <= n_rows - 1:  # (k, 0) is the diagonal's last cell
            out[-1] = dk[-1]
        elif begin == "cols" and k <= n_cols - 1:  # (0, k) is its first
            out[0] = dk[0]
    return P


def soft_backward_diagonals(dp, P, gamma: float, sym2: bool, begin: str | None, end: str | None, line):
    """``dcost/dd (R, C, B)`` from the padded forward ``P`` and the end-line weights ``line``.

    ``line`` is ``(R, B)`` (``end="rows"``: the last column), ``(C, B)`` (``end="cols"``: the last
    row) or ignored for a fixed end (the corner gets weight 1).
    """
    n_rows, n_cols = dp.shape[0] - 1, dp.shape[1] - 1
    R, d = P[1:, 1:], dp[1:, 1:]
    inv = 1.0 / gamma
    # pi_*[i, j]: probability that the path into (i, j) came by that step (padded predecessors are +inf);
    # stored with a trailing zero row/col so that the successors of the last row/col read 0
    pis = []
    for pred in (P[:-1, :-1], P[:-1, 1:], P[1:, :-1]):
        buf = torch.empty_like(dp)
        buf[-1] = 0.0
        buf[:, -1] = 0.0
        inner = torch.sub(R, pred, out=buf[:-1, :-1]).sub_(d)
        if sym2 and not pis:
            inner.sub_(d)
        inner.mul_(inv).exp_()
        pis.append(buf)
    Pd, Pv, Ph = pis
    for buf in pis:
        buf[0, 0] = 0.0  # (0, 0) is a start cell
    if begin == "rows":
        Pv[:-1, 0] = 0.0
    elif begin == "cols":
        Ph[0, :-1] = 0.0
    E = torch.empty_like(dp)
    E[-1] = 0.0
    E[:, -1] = 0.0
    for k in range(n_rows + n_cols - 2, -1, -1):
        lo, hi = max(0, k - n_cols + 1), min(k, n_rows - 1)
        L = hi - lo + 1
        j0 = k - lo
        out = _diag(E, lo, j0, L, 0)
        torch.mul(_diag(E, lo + 1, j0 + 1, L, 0), _diag(Pd, lo + 1, j0 + 1, L, 0), out=out)
        out.addcmul_(_diag(E, lo + 1, j0, L, 0), _diag(Pv, lo + 1, j0, L, 0))
        out.addcmul_(_diag(E, lo, j0 + 1, L, 0), _diag(Ph, lo, j0 + 1, L, 0))
        if end is None:
            if k == n_rows + n_cols - 2:
                out += 1.0
        elif end == "rows":
            if k >= n_cols - 1:  # first cell is (lo, C-1): last column
                out[0] += line[lo]
        elif hi == n_rows - 1:  # last cell is (R-1, k-R+1): last row
            out[-1] += line[k - n_rows + 1]
    E = E[:-1, :-1]
    if sym2:  # dR/dd = 2 pi_d + pi_v + pi_h = 1 + pi_d (start cells: 1)
        return E * (1.0 + Pd[:-1, :-1])
    return E
