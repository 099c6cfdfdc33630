"""Soft-DTW: brute force over all paths, hand-written backward vs autograd of a naive recursion, gradcheck."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from tests.functional._dtw_brute import brute_force
from torchmotion.functional.dtw import dtw
from torchmotion.functional.soft_dtw import soft_dtw, soft_dtw_onset

PATTERNS = ["symmetric2", "symmetric1"]
BOUNDS = [None, "query", "reference"]


def naive_soft_dtw(q, r, gamma, pattern, begin, end):
    """Cell-by-cell soft-DTW in plain autograd (independent of the row solver)."""
    tq, tr = q.shape[0], r.shape[0]
    d = ((q[:, None, :] - r[None, :, :]) ** 2).sum(-1)
    R = {}
    w = 2.0 if pattern == "symmetric2" else 1.0
    for i in range(tq):
        for j in range(tr):
            start = (i, j) == (0, 0) or (begin == "query" and j == 0) or (begin == "reference" and i == 0)
            if start:
                R[i, j] = d[i, j]
                continue
            cands = []
            if i > 0 and j > 0:
                cands.append(R[i - 1, j - 1] + w * d[i, j])
            if i > 0:
                cands.append(R[i - 1, j] + d[i, j])
            if j > 0:
                cands.append(R[i, j - 1] + d[i, j])
            R[i, j] = -gamma * torch.logsumexp(-torch.stack(cands) / gamma, 0)
    line = {None: [(tq - 1, tr - 1)], "query": [(i, tr - 1) for i in range(tq)],
            "reference": [(tq - 1, j) for j in range(tr)]}[end]
    return -gamma * torch.logsumexp(-torch.stack([R[c] for c in line]) / gamma, 0)


@pytest.mark.parametrize("pattern,begin,end", list(itertools.product(PATTERNS, BOUNDS, BOUNDS)))
def test_equals_brute_force_over_paths(pattern, begin, end):
    gen = np.random.default_rng(7)
    for tq, tr in [(3, 4), (4, 3), (1, 3), (3, 3)]:
        q, r = gen.normal(size=(tq, 2)), gen.normal(size=(tr, 2))
        along = (begin or "query", end or "query")
        got = soft_dtw(torch.from_numpy(q), torch.from_numpy(r), 0.7, pattern, begin is not None, end is not None,
                       along)
        _, total, p_start = brute_force(q, r, pattern, begin, end, gamma=0.7)
        torch.testing.assert_close(got, torch.tensor(total, dtype=torch.float64), rtol=1e-10, atol=1e-10)
        if begin is not None:
            on = soft_dtw_onset(torch.from_numpy(q), torch.from_numpy(r), 0.7, pattern, end is not None, along)
            torch.testing.assert_close(on.probabilities, torch.from_numpy(p_start), rtol=1e-9, atol=1e-12)
            torch.testing.assert_close(on.expected, torch.tensor(float((p_start * np.arange(len(p_start))).sum()),
                                                                 dtype=torch.float64))


@pytest.mark.parametrize("pattern,begin,end", list(itertools.product(PATTERNS, BOUNDS, BOUNDS)))
def test_backward_equals_autograd_of_naive(pattern, begin, end):
    along = (begin or "query", end or "query")
    for tq, tr in [(4, 6), (6, 4)]:
        q = torch.randn(tq, 2, dtype=torch.float64, requires_grad=True)
        r = torch.randn(tr, 2, dtype=torch.float64, requires_grad=True)
        cost = soft_dtw(q, r, 0.5, pattern, begin is not None, end is not None, along)
        gq, gr = torch.autograd.grad(cost, (q, r))
        ref = naive_soft_dtw(q, r, 0.5, pattern, begin, end)
        nq, nr = torch.autograd.grad(ref, (q, r))
        torch.testing.assert_close(cost, ref)
        torch.testing.assert_close(gq, nq)
        torch.testing.assert_close(gr, nr)


@pytest.mark.parametrize("along", ["query", "reference", ("query", "reference")])
def test_gradcheck_float64(along):
    q = torch.randn(2, 4, 2, dtype=torch.float64, requires_grad=True)
    r = torch.randn(2, 5, 2, dtype=torch.float64, requires_grad=True)
    for pattern in PATTERNS:
        assert torch.autograd.gradcheck(lambda a, b: soft_dtw(a, b, 0.3, pattern, True, True, along), (q, r))


def test_gamma_tensor_gradient_and_onset_gradcheck():
    q = torch.randn(5, 2, dtype=torch.float64, requires_grad=True)
    r = torch.randn(4, 2, dtype=torch.float64, requires_grad=True)
    g = torch.tensor(0.4, dtype=torch.float64, requires_grad=True)
    # a tensor gamma goes through autograd of the row recursion: same value and gradient
    torch.testing.assert_close(soft_dtw(q, r, g, open_begin=True, open_end=True), soft_dtw(q, r, 0.4, open_begin=True,
                                                                                            open_end=True))
    assert torch.autograd.gradcheck(lambda a, b, c: soft_dtw(a, b, c, open_begin=True, open_end=True), (q, r, g))
    assert torch.autograd.gradcheck(lambda a, b, c: soft_dtw_onset(a, b, c).expected, (q, r, g))


def test_second_derivatives():
    q = torch.randn(4, 2, dtype=torch.float64, requires_grad=True)
    r = torch.randn(5, 2, dtype=torch.float64, requires_grad=True)
    g = torch.tensor(0.5, dtype=torch.float64)
    assert torch.autograd.gradgradcheck(lambda a, b: soft_dtw(a, b, g, open_begin=True, open_end=True), (q, r))
    (grad,) = torch.autograd.grad(soft_dtw(q, r, 0.5), q, create_graph=True)
    with pytest.raises(RuntimeError):  # the hand-written backward refuses, rather than being silently wrong
        grad.sum().backward()


def test_small_gamma_equals_hard_dtw():
    q = torch.randn(3, 12, 2, dtype=torch.float64)
    r = torch.randn(3, 20, 2, dtype=torch.float64)
    for pattern in PATTERNS:
        for along in ["query", "reference", ("query", "reference")]:
            hard = dtw(q, r, pattern, True, True, along)
            soft = soft_dtw(q, r, 1e-4, pattern, True, True, along)
            # soft cost = hard - gamma log(#near-optimal paths): within gamma * log(#paths)
            assert torch.all(soft <= hard.cost + 1e-9)
            torch.testing.assert_close(soft, hard.cost, rtol=0, atol=1e-4 * 40)
            on = soft_dtw_onset(q, r, 1e-4, pattern, True, along)
            assert torch.equal(on.probabilities.argmax(-1), hard.start)


def test_batch_broadcast_and_float32():
    q = torch.randn(2, 3, 6, 2)
    r = torch.randn(3, 9, 2)
    cost = soft_dtw(q, r, 1.0, open_begin=True, open_end=True)
    assert cost.shape == (2, 3) and cost.dtype == torch.float32
    for a, b in itertools.product(range(2), range(3)):
        torch.testing.assert_close(cost[a, b], soft_dtw(q[a, b], r[b], 1.0, open_begin=True, open_end=True))
    c64 = soft_dtw(q.double(), r.double(), 1.0, open_begin=True, open_end=True)
    torch.testing.assert_close(cost.double(), c64, rtol=1e-5, atol=1e-4)
    on = soft_dtw_onset(q, r, 1.0)
    assert on.probabilities.shape == (2, 3, 6)
    torch.testing.assert_close(on.probabilities.sum(-1), torch.ones(2, 3))


def test_bad_input():
    q, r = torch.randn(5, 2), torch.randn(6, 2)
    with pytest.raises(ValueError, match="gamma"):
        soft_dtw(q, r, 0.0)
    with pytest.raises(ValueError, match="step_pattern"):
        soft_dtw(q, r, 1.0, "asymmetric")
    with pytest.raises(ValueError, match="joints"):
        soft_dtw(q, torch.randn(6, 3))
    with pytest.raises(ValueError, match="NaN"):
        soft_dtw_onset(torch.full((5, 2), float("nan")), r)
