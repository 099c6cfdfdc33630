"""Soft-DTW with free start/end, a hand-written backward, and the distribution over start indices.

The soft minimum :math:`\\mathrm{min}_\\gamma(a_1, \\dots) = -\\gamma \\log \\sum_k e^{-a_k/\\gamma}` replaces
``min`` in the recurrences of :mod:`torchmotion.functional.dtw` (same conventions: query along the rows,
``symmetric2`` weights ``(2, 1, 1)`` or ``symmetric1``, ``open_begin``/``open_end``/``along``, start cells
``D(i, 0) = d(i, 0)`` or ``D(0, j) = d(0, j)`` that a path never re-enters). The soft cost is
:math:`-\\gamma \\log \\sum_{\\text{paths}} e^{-\\text{cost}/\\gamma}` over all admissible paths, and tends to
the hard DTW cost as :math:`\\gamma \\to 0`.

The backward pass is the expected-alignment recursion (Cuturi & Blondel 2017) in a
:class:`torch.autograd.Function`, solved backwards one anti-diagonal at a time like its forward:
``E(i, j) = dcost/dR(i, j)`` is the probability that the Gibbs distribution over paths visits cell
``(i, j)``. A row-by-row twin (each row at once: the horizontal step unrolls to a ``logcumsumexp``,
reversed in the backward) in plain differentiable torch ops serves a learnable (tensor) gamma and the
differentiable onset. On the start cells it is the distribution of the
start index, which is the expected onset of :func:`soft_dtw_onset`.
"""

from __future__ import annotations

import math  # noqa: F401  (doctest)
from dataclasses import dataclass

import torch

from ._dtw_common import SYMMETRIC_PATTERNS, check_pair, local_cost_matrix, parse_boundary
from ._soft_dtw_diagonals import padded_cost, soft_backward_diagonals, soft_forward_diagonals

__all__ = ["soft_dtw", "soft_dtw_onset", "SoftOnset"]


def _softmin2(a: torch.Tensor, b: torch.Tensor, gamma) -> torch.Tensor:
    return -gamma * torch.logaddexp(-a / gamma, -b / gamma)


def _forward_rows(d: torch.Tensor, gamma, sym2: bool, begin: str | None) -> torch.Tensor:
    """Soft accumulated cost ``R (rows, cols, B)`` of local costs ``d (rows, cols, B)`` (autograd-safe)."""
    rows = []
    for i in range(d.shape[0]):
        di = d[i]
        if i == 0:
            Ri = di if begin == "cols" else di.cumsum(0)  # one path into each cell of the first row
        else:
            P = rows[-1]
            if sym2:
                c1 = _softmin2(P[:-1] + 2.0 * di[1:], P[1:] + di[1:], gamma)
            else:
                c1 = _softmin2(P[:-1], P[1:], gamma) + di[1:]
            c0 = di[:1] if begin == "rows" else P[:1] + di[:1]
            c = torch.cat([c0, c1])
            S = di.cumsum(0)
            # R_j = min_gamma(c_j, R_{j-1} + d_j) = S_j + min_gamma_{k<=j}(c_k - S_k)
            Ri = S - gamma * torch.logcumsumexp((S - c) / gamma, 0)
        rows.append(Ri)
    return torch.stack(rows)


def _terminal(R: torch.Tensor, gamma, end: str | None):
    """Soft cost and its gradient with respect to the end-line cells (as a full ``(rows, cols, B)`` map)."""
    tau = torch.zeros_like(R)
    if end is None:
        cost = R[-1, -1]
        tau[-1, -1] = 1.0
    elif end == "rows":  # end line = last column, varying along the rows
        line = R[:, -1]
        cost = -gamma * torch.logsumexp(-line / gamma, 0)
        tau[:, -1] = torch.softmax(-line / gamma, 0)
    else:
        line = R[-1]
        cost = -gamma * torch.logsumexp(-line / gamma, 0)
        tau[-1] = torch.softmax(-line / gamma, 0)
    return cost, tau


def _backward_rows(d, R, tau, gamma, sym2: bool, begin: str | None):
    """Expected alignment ``E (rows, cols, B)`` and ``dcost/dd``; autograd-safe (no in-place on inputs)."""
    n_rows = d.shape[0]
    w = 2.0 if sym2 else 1.0
    Pd = torch.exp((R[1:, 1:] - R[:-1, :-1] - w * d[1:, 1:]) / gamma)  # into (i, j) from (i-1, j-1)
    Pv = torch.exp((R[1:] - R[:-1] - d[1:]) / gamma)  # into (i, j) from (i-1, j)
    if begin == "rows":  # (i, 0) are start cells: nothing enters them
        Pv = torch.cat([torch.zeros_like(Pv[:, :1]), Pv[:, 1:]], 1)
    Q = (R - d.cumsum(1)) / gamma
    tiny = torch.finfo(d.dtype).tiny
    E_rows = [None] * n_rows
    for i in range(n_rows - 1, -1, -1):
        b = tau[i]
        if i < n_rows - 1:
            nxt = E_rows[i + 1]
            b = b + nxt * Pv[i] + torch.cat([nxt[1:] * Pd[i], torch.zeros_like(nxt[:1])])
        if i == 0 and begin == "cols":  # (0, j) are start cells: no horizontal chain in row 0
            E_rows[i] = b
            continue
        # E_j = b_j + pi_h(j+1) E_{j+1} = sum_{k>=j} b_k exp(Q_k - Q_j)
        acc = torch.logcumsumexp((torch.log(b.clamp_min(tiny)) + Q[i]).flip(0), 0).flip(0)
        E_rows[i] = torch.exp(acc - Q[i])
    E = torch.stack(E_rows)
    if sym2:  # dR/dd = 2 pi_d + pi_v + pi_h = 1 + pi_d
        grad_d = E * (1.0 + torch.nn.functional.pad(Pd, (0, 0, 1, 0, 1, 0)))
    else:
        grad_d = E
    return E, grad_d


class _SoftDTW(torch.autograd.Function):
    """Soft-DTW cost of flat pairs ``(B, Tq, D) x (B, Tr, D)`` with the E-matrix backward (gamma a float).

    Solved along anti-diagonals (:mod:`._soft_dtw_diagonals`), which avoids the slow ``logcumsumexp``
    of the row form; the row form (:func:`_forward_rows`, :func:`_backward_rows`) is the autograd-safe
    twin used for a tensor gamma and for :func:`soft_dtw_onset`.

    The local cost is formed inside too, and its gradient taken in closed form,
    ``dq_i = 2 sum_j G_ij (q_i - r_j)`` with ``G = dcost/dd``: two batched matrix products instead of
    autograd through a ``(B, Tq, Tr, D)`` broadcast.
    """

    @staticmethod
    def forward(ctx, query, reference, gamma, sym2, begin, end, transpose):
        with torch.no_grad():
            d = local_cost_matrix(query, reference)  # (B, Tq, Tr)
            dp = padded_cost(d.permute(2, 1, 0) if transpose else d.permute(1, 2, 0))
            P = soft_forward_diagonals(dp, gamma, sym2, begin)
            R = P[1:, 1:]
            if end is None:
                cost, line = R[-1, -1], R[-1, -1:]
            else:
                line = R[:, -1] if end == "rows" else R[-1]
                cost = -gamma * torch.logsumexp(-line / gamma, 0)
                line = torch.softmax(-line / gamma, 0)
        ctx.save_for_backward(query, reference, dp, P, line)
        ctx.options = (gamma, sym2, begin, end, transpose)
        return cost

    @staticmethod
    @torch.autograd.function.once_differentiable  # second derivatives: use a tensor gamma (autograd path)
    def backward(ctx, grad_cost):
        query, reference, dp, P, line = ctx.saved_tensors
        gamma, sym2, begin, end, transpose = ctx.options
        gL = soft_backward_diagonals(dp, P, gamma, sym2, begin, end, line) * grad_cost
        G = gL.permute(2, 1, 0) if transpose else gL.permute(2, 0, 1)  # (B, Tq, Tr)
        grad_q = 2.0 * (query * G.sum(-1, keepdim=True) - torch.bmm(G, reference))
        grad_r = 2.0 * (reference * G.sum(-2).unsqueeze(-1) - torch.bmm(G.transpose(1, 2), query))
        return grad_q, grad_r, None, None, None, None, None


def _prepare(query, reference, gamma, step_pattern, open_begin, open_end, along, local_cost=True):
    if step_pattern not in SYMMETRIC_PATTERNS:
        raise ValueError(f"soft-DTW supports step_pattern in {SYMMETRIC_PATTERNS}; got {step_pattern!r}")
    if isinstance(gamma, torch.Tensor):
        if gamma.numel() != 1 or not bool(gamma.detach() > 0):
            raise ValueError(f"gamma must be one positive number; got {gamma}")
    elif not gamma > 0:
        raise ValueError(f"gamma must be positive; got {gamma}")
    boundary = parse_boundary(open_begin, open_end, along)
    query, reference, batch_shape = check_pair(query, reference)
    transpose = query.shape[-2] > reference.shape[-2]  # loop over the shorter sequence
    axis = {"query": "cols" if transpose else "rows", "reference": "rows" if transpose else "cols"}
    begin = None if boundary.begin is None else axis[boundary.begin]
    end = None if boundary.end is None else axis[boundary.end]
    q = query.reshape(-1, *query.shape[-2:])
    r = reference.reshape(-1, *reference.shape[-2:])
    if not local_cost:
        return q, r, begin, end, batch_shape, transpose
    d = local_cost_matrix(q, r)
    dL = (d.permute(2, 1, 0) if transpose else d.permute(1, 2, 0)).contiguous()
    return dL, begin, end, batch_shape, transpose


def soft_dtw(
    query: torch.Tensor,
    reference: torch.Tensor,
    gamma: float | torch.Tensor = 1.0,
    step_pattern: str = "symmetric2",
    open_begin: bool = False,
    open_end: bool = False,
    along: str | tuple[str, str] = "query",
) -> torch.Tensor:
    """Soft-DTW cost, differentiable in query, reference (and gamma when it is a tensor).

    .. math:: R(i, j) = \\mathrm{min}_\\gamma\\big(R(i-1, j-1) + 2d,\\; R(i-1, j) + d,\\; R(i, j-1) + d\\big)

    Args:
        query, reference: as for :func:`torchmotion.functional.dtw.dtw`.
        gamma: temperature (> 0); a float uses the hand-written backward (first derivatives only),
            a tensor autograd of the row recursion (gamma can be learned, and double backward works).
        step_pattern: ``"symmetric2"`` or ``"symmetric1"``.
        open_begin, open_end, along: free start/end, as for :func:`~torchmotion.functional.dtw.dtw`.

    Returns:
        ``(*B,)`` soft cost.

    Shape:
        query ``(*B, Tq, D)``, reference ``(*B, Tr, D)`` -> ``(*B,)``.

    Every path of ``symmetric2`` between constant sequences costs ``Tq + Tr - 1`` times ``d``; the 25
    paths of a 3 x 4 grid (a Delannoy number) lower the soft cost by ``gamma log 25``:

    >>> q, r = torch.zeros(3, 1, dtype=torch.float64), torch.ones(4, 1, dtype=torch.float64)
    >>> round(float(soft_dtw(q, r, gamma=0.5)), 6) == round(6 - 0.5 * math.log(25), 6)
    True
    """
    sym2 = step_pattern == "symmetric2"
    if isinstance(gamma, torch.Tensor):
        dL, begin, end, batch_shape, _ = _prepare(query, reference, gamma, step_pattern, open_begin, open_end, along)
        gamma = gamma.to(dL.dtype).reshape(())
        cost, _ = _terminal(_forward_rows(dL, gamma, sym2, begin), gamma, end)
    else:
        q, r, begin, end, batch_shape, transpose = _prepare(query, reference, gamma, step_pattern, open_begin,
                                                            open_end, along, local_cost=False)
        cost = _SoftDTW.apply(q, r, float(gamma), sym2, begin, end, transpose)
    return cost.reshape(batch_shape)


@dataclass
class SoftOnset:
    """Distribution of the start index under the Gibbs distribution over paths.

    Attributes:
        probabilities: ``(*B, L)`` probability that the path starts at each start cell (L = Tq when the
            start is free along the query, Tr along the reference); sums to one.
        expected: ``(*B,)`` expected start index ``sum_s s p(s)`` (a differentiable onset).
        cost: ``(*B,)`` soft-DTW cost.
    """

    probabilities: torch.Tensor
    expected: torch.Tensor
    cost: torch.Tensor


def soft_dtw_onset(
    query: torch.Tensor,
    reference: torch.Tensor,
    gamma: float | torch.Tensor = 1.0,
    step_pattern: str = "symmetric2",
    open_end: bool = True,
    along: str | tuple[str, str] = ("query", "reference"),
) -> SoftOnset:
    """Expected onset: the distribution over start indices of soft-DTW with a free start.

    The start is always free (``open_begin=True``) along ``along``'s begin axis; the defaults are the
    onset-detection setting (query = latest window, reference = a model's mean; start free along the
    query, end free along the reference). ``p(s)`` is the gradient of the soft cost with respect to the
    cost of start cell ``s``, computed by the same expected-alignment recursion as the backward pass,
    in differentiable torch ops (so the expected onset can be trained through, gamma included).

    Shape:
        query ``(*B, Tq, D)``, reference ``(*B, Tr, D)`` -> probabilities ``(*B, L)``, expected ``(*B,)``.
    """
    dL, begin, end, batch_shape, _ = _prepare(query, reference, gamma, step_pattern, True, open_end, along)
    if isinstance(gamma, torch.Tensor):
        gamma = gamma.to(dL.dtype).reshape(())
    sym2 = step_pattern == "symmetric2"
    R = _forward_rows(dL, gamma, sym2, begin)
    cost, tau = _terminal(R, gamma, end)
    E, _ = _backward_rows(dL, R, tau, gamma, sym2, begin)
    p = E[:, 0] if begin == "rows" else E[0]  # (L, B) on the start cells
    p = p.t()
    index = torch.arange(p.shape[-1], dtype=p.dtype, device=p.device)
    expected = (p * index).sum(-1)
    return SoftOnset(
        probabilities=p.reshape(*batch_shape, p.shape[-1]) if len(batch_shape) else p.reshape(p.shape[-1]),
        expected=expected.reshape(batch_shape),
        cost=cost.reshape(batch_shape),
    )
