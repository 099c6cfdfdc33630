"""Brute-force enumeration of every warping path on tiny grids (the independent reference of the DTW tests).

A path starts at a start cell (``(0, 0)``; any ``(i, 0)`` when the begin is free along the query; any
``(0, j)`` when free along the reference), moves by the pattern's steps and never enters a start cell again.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

STEPS = {
    "symmetric2": [((1, 1), 2.0), ((1, 0), 1.0), ((0, 1), 1.0)],
    "symmetric1": [((1, 1), 1.0), ((1, 0), 1.0), ((0, 1), 1.0)],
    "asymmetric": [((1, 0), 1.0), ((1, 1), 1.0), ((1, 2), 1.0)],
}


def start_cells(tq, tr, begin):
    if begin is None:
        return [(0, 0)]
    if begin == "query":
        return [(i, 0) for i in range(tq)]
    return [(0, j) for j in range(tr)]


def all_paths(d: np.ndarray, pattern: str, begin):
    """Yield (cells, cost) for every admissible path (any end cell)."""
    tq, tr = d.shape
    starts = set(start_cells(tq, tr, begin))

    def extend(path, cost):
        yield path, cost
        i, j = path[-1]
        for (di, dj), w in STEPS[pattern]:
            a, b = i + di, j + dj
            if a < tq and b < tr and (a, b) not in starts:
                yield from extend(path + [(a, b)], cost + w * d[a, b])

    for s in starts:
        yield from extend([s], d[s])


def end_line(tq, tr, end):
    if end is None:
        return [(tq - 1, tr - 1)]
    if end == "query":
        return [(i, tr - 1) for i in range(tq)]
    return [(tq - 1, j) for j in range(tr)]


def brute_force(q: np.ndarray, r: np.ndarray, pattern: str, begin, end, gamma: float | None = None):
    """Per end-line cell: (min cost, start index of the argmin path, argmin path) or the soft-min cost.

    With ``gamma`` the per-cell value is ``-gamma log sum_paths exp(-cost/gamma)`` and the start
    distribution over all paths into the whole end line is returned too.
    """
    d = ((q[:, None, :] - r[None, :, :]) ** 2).sum(-1)
    tq, tr = d.shape
    line = end_line(tq, tr, end)
    index = {cell: k for k, cell in enumerate(line)}
    best = [(math.inf, None, None)] * len(line)
    soft = [[] for _ in line]
    start_soft = {}
    for path, cost in all_paths(d, pattern, begin):
        k = index.get(path[-1])
        if k is None:
            continue
        s0 = path[0][0] if begin == "query" else path[0][1] if begin == "reference" else 0
        if cost < best[k][0]:
            best[k] = (cost, s0, path)
        soft[k].append(cost)
        start_soft.setdefault(s0, []).append(cost)
    if gamma is None:
        return best
    lse = lambda xs: -gamma * np.logaddexp.reduce(-np.asarray(xs) / gamma) if xs else math.inf  # noqa: E731
    per_cell = [lse(xs) for xs in soft]
    total = lse([c for xs in soft for c in xs])
    n_start = tq if begin == "query" else tr if begin == "reference" else 1
    p_start = np.zeros(n_start)
    for s0, xs in start_soft.items():
        p_start[s0] = np.exp(-(lse(xs) - total) / gamma)
    return per_cell, total, p_start


__all__ = ["brute_force", "all_paths", "itertools"]
