"""Batched dynamic time warping with free start/end, all end-line matches and their starts.

Conventions (the online onset detector is tested against these, keep them):

* The **query** indexes the rows ``i`` (``Tq``), the **reference** the columns ``j`` (``Tr``) of the
  accumulated cost matrix ``D``; the local cost is ``d(i, j) = ||q_i - r_j||^2`` (squared Euclidean).
* ``step_pattern``:

  - ``"symmetric2"`` (symmetric, slope constraint 0, the paper's):
    ``D(i,j) = min(D(i-1,j-1) + 2d, D(i-1,j) + d, D(i,j-1) + d)``, ``D(0,0) = d(0,0)``.
  - ``"symmetric1"``: ``D(i,j) = d + min(D(i-1,j-1), D(i-1,j), D(i,j-1))`` (dtaidistance, tslearn).
  - ``"asymmetric"`` (dtw-python's): ``D(i,j) = d + min(D(i-1,j), D(i-1,j-1), D(i-1,j-2))``; every step
    advances the query by one sample.

* ``open_begin`` frees the start along one axis: along the query, a path may start at any ``(i, 0)``
  and ``D(i, 0) = d(i, 0)`` (the paper's ``D(i, 1) = d(i, 1)``); along the reference, at any ``(0, j)``
  with ``D(0, j) = d(0, j)`` (dtw-python's ``open_begin``). A path never re-enters a start cell.
* ``open_end`` frees the end along one axis: along the query the **end line** is the last column
  ``D(:, Tr-1)`` (a match ends at query sample ``i2``); along the reference it is the last row
  ``D(Tq-1, :)`` (a match ends at reference sample ``j2``; dtw-python's ``open_end``).
* ``along`` names the axis for both, or is a pair ``(begin_axis, end_axis)``: segmentation uses
  ``open_begin=open_end=True, along="query"``; onset detection ``along=("query", "reference")``.
* Costs are not normalised (dtw-python divides by ``Tq + Tr`` or ``Tq`` for its ``normalizedDistance``).
* Indices are 0-based sample indices; a match's ``start`` is the index of its start cell along the
  begin axis (0 when the begin is fixed) and its ``end`` the index along the end line, both inclusive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ._dtw_common import SYMMETRIC_PATTERNS, check_pair, check_pattern, parse_boundary, to_inner_batch
from ._dtw_diagonals import hard_diagonals
from ._dtw_rows import hard_rows

#: Batch size from which the anti-diagonal solver is used (its many short ops pay off only in bulk).
_DIAGONAL_MIN_BATCH = 16

__all__ = ["DTWResult", "DTWMatches", "dtw", "dtw_matches", "local_minima", "warping_path"]


@dataclass
class DTWMatches:
    """Every local minimum of the end line, as a fixed-size mask (batch friendly).

    Attributes:
        is_match: ``(*B, L)`` bool, True where the end line has a local minimum.
        cost: ``(*B, L)`` accumulated cost at each end-line cell.
        start: ``(*B, L)`` start index (along the begin axis) of the optimal path into each cell.
        end: ``(L,)`` the end-line cell's index (``i2`` along the query or ``j2`` along the reference).
    """

    is_match: torch.Tensor
    cost: torch.Tensor
    start: torch.Tensor
    end: torch.Tensor

    def as_list(self) -> list[tuple[int, int, float]]:
        """``[(start, end, cost), ...]`` of an unbatched result, in end order."""
        if self.is_match.ndim != 1:
            raise ValueError(f"as_list needs an unbatched result; is_match has shape {tuple(self.is_match.shape)}")
        where = torch.nonzero(self.is_match).flatten().tolist()
        return [(int(self.start[k]), int(self.end[k]), float(self.cost[k])) for k in where]


@dataclass
class DTWResult:
    """Output of :func:`dtw`.

    Attributes:
        cost: ``(*B,)`` cost of the best admissible path (min over the end line).
        accumulated: ``(*B, Tq, Tr)`` accumulated cost matrix ``D`` (``None`` if not asked for).
        end_costs: ``(*B, L)`` ``D`` along the end line (``L = Tq``, ``Tr`` or 1 when the end is fixed).
        end_starts: ``(*B, L)`` start index of the best path into each end-line cell.
        end: ``(*B,)`` end-line index of the best path; ``start``: ``(*B,)`` its start index.
        step_pattern, begin_along, end_along: how to read the above (``None`` = fixed corner).
    """

    cost: torch.Tensor
    accumulated: torch.Tensor | None
    end_costs: torch.Tensor
    end_starts: torch.Tensor
    end: torch.Tensor
    start: torch.Tensor
    step_pattern: str
    begin_along: str | None
    end_along: str | None

    def matches(self) -> DTWMatches:
        """All local minima of the end line (see :func:`local_minima`)."""
        L = self.end_costs.shape[-1]
        return DTWMatches(
            is_match=local_minima(self.end_costs),
            cost=self.end_costs,
            start=self.end_starts,
            end=torch.arange(L, device=self.end_costs.device),
        )


def dtw(
    query: torch.Tensor,
    reference: torch.Tensor,
    step_pattern: str = "symmetric2",
    open_begin: bool = False,
    open_end: bool = False,
    along: str | tuple[str, str] = "query",
    return_accumulated: bool = True,
) -> DTWResult:
    """Dynamic time warping of batches of query/reference pairs (see the module docstring for semantics).

    The grid is solved without a Python loop over cells (pure torch, runs on any device): one row at a
    time with a ``cumsum``/``cummin`` scan (the shorter sequence indexes the loop for the symmetric
    patterns) for small batches, one anti-diagonal at a time for big ones.

    Args:
        query: the sequence along the rows (e.g. a raw recording, or the latest window).
        reference: the sequence along the columns (e.g. a demonstration or a model's mean).
        step_pattern: ``"symmetric2"`` (default), ``"symmetric1"`` or ``"asymmetric"``.
        open_begin: free the start along the ``along`` (begin) axis.
        open_end: free the end along the ``along`` (end) axis.
        along: ``"query"``, ``"reference"`` or ``(begin_axis, end_axis)``.
        return_accumulated: keep the whole ``D`` (else ``accumulated`` is ``None``: less memory
            traffic for big batches of which only the costs are needed).

    Returns:
        :class:`DTWResult`.

    Shape:
        query ``(*B, Tq, D)``, reference ``(*B, Tr, D)`` (batch shapes broadcast) ->
        cost ``(*B,)``, accumulated ``(*B, Tq, Tr)``, end_costs/end_starts ``(*B, L)``.

    >>> q = torch.tensor([[0.], [0.], [1.], [2.], [0.]])
    >>> r = torch.tensor([[1.], [2.]])
    >>> res = dtw(q, r, open_begin=True, open_end=True, along="query")
    >>> res.cost.item(), res.start.item(), res.end.item()
    (0.0, 2, 3)
    """
    check_pattern(step_pattern)
    boundary = parse_boundary(open_begin, open_end, along)
    query, reference, batch_shape = check_pair(query, reference)
    ends = _solve(query, reference, step_pattern, boundary, return_accumulated)
    acc, last_col, last_row, st_col, st_row = ends
    if boundary.end is None:
        end_costs, end_starts = last_row[:, -1:], st_row[:, -1:]
    elif boundary.end == "query":
        end_costs, end_starts = last_col, st_col
    else:
        end_costs, end_starts = last_row, st_row
    cost, end = end_costs.min(-1)
    start = end_starts.gather(-1, end.unsqueeze(-1)).squeeze(-1)
    unflat = lambda x: x.reshape(tuple(batch_shape) + tuple(x.shape[1:]))  # noqa: E731
    return DTWResult(
        cost=unflat(cost),
        accumulated=None if acc is None else unflat(acc),
        end_costs=unflat(end_costs),
        end_starts=unflat(end_starts),
        end=unflat(end),
        start=unflat(start),
        step_pattern=step_pattern,
        begin_along=boundary.begin,
        end_along=boundary.end,
    )


def _solve(query, reference, step_pattern, boundary, return_accumulated, method=None):
    """Run a solver; returns ``(acc (B, Tq, Tr) | None, last_col (B, Tq), last_row (B, Tr), starts...)``."""
    Tq, Tr = query.shape[-2], reference.shape[-2]
    qL, rL = to_inner_batch(query), to_inner_batch(reference)
    B = qL.shape[-1]
    if method is None:
        method = "diagonals" if B >= _DIAGONAL_MIN_BATCH else "rows"
    zeros = lambda n: torch.zeros(B, n, dtype=torch.long, device=qL.device)  # noqa: E731
    if method == "diagonals":
        lines = (boundary.end == "query", boundary.end == "reference")
        acc, lc, lr, sc, sr = hard_diagonals(qL, rL, step_pattern, boundary.begin, True, return_accumulated, lines)
        acc = None if acc is None else acc.permute(2, 0, 1)
        sc = zeros(Tq) if sc is None else sc.t()
        sr = zeros(Tr) if sr is None else sr.t()
        return acc, lc.t(), lr.t(), sc, sr
    transpose = step_pattern in SYMMETRIC_PATTERNS and Tq > Tr
    axis_of = {"query": "cols" if transpose else "rows", "reference": "rows" if transpose else "cols"}
    begin = None if boundary.begin is None else axis_of[boundary.begin]
    acc, st_last_col, st_last_row = hard_rows(rL if transpose else qL, qL if transpose else rL, step_pattern,
                                              begin, track_starts=True)
    if transpose:  # internal rows are the reference: its last row is the user's last column
        acc = acc.permute(2, 1, 0)
        st_last_col, st_last_row = st_last_row, st_last_col
    else:
        acc = acc.permute(2, 0, 1)
    sc = zeros(Tq) if st_last_col is None else st_last_col.t()
    sr = zeros(Tr) if st_last_row is None else st_last_row.t()
    return acc, acc[:, :, -1], acc[:, -1, :], sc, sr


def local_minima(values: torch.Tensor) -> torch.Tensor:
    """Where a line of accumulated costs goes through a minimum.

    A finite ``v[k]`` is a local minimum when it is strictly below its left neighbour and not above its
    right one (a flat bottom counts once, at its first sample); the two ends compare with their single
    neighbour, and a line of one cell is its own minimum.

    Shape:
        ``(*B, L)`` -> ``(*B, L)`` bool.
    """
    inf = torch.full_like(values[..., :1], math.inf)
    left = torch.cat([inf, values[..., :-1]], -1)
    right = torch.cat([values[..., 1:], inf], -1)
    finite = torch.isfinite(values)
    return finite & (values < left) & (values <= right)


def dtw_matches(
    query: torch.Tensor,
    reference: torch.Tensor,
    step_pattern: str = "symmetric2",
    open_begin: bool = True,
    open_end: bool = True,
    along: str | tuple[str, str] = "query",
) -> DTWMatches:
    """All local minima of the end line of :func:`dtw` with the starts of their optimal paths.

    Same arguments as :func:`dtw` (but both ends free by default).

    Shape:
        query ``(*B, Tq, D)``, reference ``(*B, Tr, D)`` -> fields ``(*B, L)``, ``end (L,)``.
    """
    return dtw(query, reference, step_pattern, open_begin, open_end, along).matches()


def warping_path(
    query: torch.Tensor,
    reference: torch.Tensor,
    result: DTWResult,
    end: tuple[int, int] | None = None,
) -> torch.Tensor:
    """Backtrack the optimal path of one (unbatched) pair into cell ``end``.

    Args:
        query, reference: the pair given to :func:`dtw`, ``(Tq, D)`` and ``(Tr, D)``.
        result: its :class:`DTWResult`.
        end: ``(i, j)`` end cell; default the best end cell of ``result``.

    Returns:
        ``(K, 2)`` long tensor of ``(i, j)`` pairs from the start cell to ``end``.
    """
    if result.accumulated.ndim != 2:
        raise ValueError(f"warping_path needs an unbatched result; got {tuple(result.accumulated.shape)}")
    D = result.accumulated.detach().cpu().double().numpy()
    d = ((query.detach().unsqueeze(-2) - reference.detach().unsqueeze(-3)) ** 2).sum(-1).cpu().double().numpy()
    Tq, Tr = D.shape
    if end is None:
        k = int(result.end)
        end = {None: (Tq - 1, Tr - 1), "query": (k, Tr - 1), "reference": (Tq - 1, k)}[result.end_along]
    i, j = end
    pattern, begin = result.step_pattern, result.begin_along
    path = [(i, j)]
    while True:
        if (i, j) == (0, 0) or (begin == "query" and j == 0) or (begin == "reference" and i == 0):
            break
        if pattern == "asymmetric":
            steps = [(i - 1, j, 1.0), (i - 1, j - 1, 1.0), (i - 1, j - 2, 1.0)]
        elif pattern == "symmetric2":
            steps = [(i - 1, j - 1, 2.0), (i - 1, j, 1.0), (i, j - 1, 1.0)]
        else:
            steps = [(i - 1, j - 1, 1.0), (i - 1, j, 1.0), (i, j - 1, 1.0)]
        best, best_v = None, math.inf
        for a, b, w in steps:
            if a >= 0 and b >= 0 and D[a, b] + w * d[i, j] < best_v:
                best, best_v = (a, b), D[a, b] + w * d[i, j]
        if best is None:
            raise ValueError(f"cell {end} is not reachable under step pattern {pattern!r}")
        i, j = best
        path.append(best)
    return torch.tensor(path[::-1], dtype=torch.long)
