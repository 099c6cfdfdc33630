"""Streaming subsequence DTW: exact against recomputing the windowed DTW from scratch (NumPy float64)."""

from __future__ import annotations

import numpy as np
import torch

from torchmotion.functional.streaming_dtw import (
    BIG,
    slot_starts,
    soft_streaming_dtw_onset,
    streaming_dtw_match,
    streaming_dtw_update,
)


def window_dtw(query, reference):
    """Windowed DTW as in the paper, free start along the query, with start tracking (brute force)."""
    X, N = len(query), len(reference)
    d = ((query[:, None, :] - reference[None, :, :]) ** 2).sum(-1)
    D = np.full((X, N), np.inf)
    S = np.zeros((X, N), dtype=int)
    for i in range(X):
        for j in range(N):
            if j == 0:
                D[i, 0], S[i, 0] = d[i, 0], i
                continue
            cands = [(D[i, j - 1] + d[i, j], S[i, j - 1])]
            if i > 0:
                cands += [(D[i - 1, j - 1] + 2 * d[i, j], S[i - 1, j - 1]), (D[i - 1, j] + d[i, j], S[i - 1, j])]
            D[i, j], S[i, j] = min(cands, key=lambda c: c[0])
    return D[-1], S[-1]


def run_stream(stream, reference, X, gamma=None):
    M, N, _ = reference.shape
    rows = torch.full((1, M, X, N), BIG, dtype=torch.float64)
    out = []
    for t in range(len(stream)):
        count = torch.tensor([t])
        rows = streaming_dtw_update(rows, stream[t][None], reference, torch.remainder(count, X), gamma=gamma)
        out.append(rows.clone())
    return out


def test_rows_equal_recomputed_window():
    g = torch.Generator().manual_seed(3)
    X, N, D = 8, 12, 2
    reference = torch.cumsum(torch.randn(1, N, D, generator=g, dtype=torch.float64), 1)
    stream = torch.cumsum(torch.randn(25, D, generator=g, dtype=torch.float64), 0)
    all_rows = run_stream(stream, reference, X)
    for t in range(X - 1, len(stream)):
        rows = all_rows[t]
        last_row, best = rows.min(-2)
        starts = slot_starts(torch.tensor([t + 1]), X)[0]
        ref_row, ref_start = window_dtw(stream[t - X + 1 : t + 1].numpy(), reference[0].numpy())
        np.testing.assert_allclose(last_row[0, 0].numpy(), ref_row, rtol=1e-12)
        np.testing.assert_array_equal(starts[best[0, 0]].numpy(), ref_start + t - X + 1)


def test_match_rule_and_min_start():
    # a stream that rests, then plays the reference: the onset is the first reference sample
    N, D, X = 40, 2, 30
    s = torch.linspace(0, 1, N, dtype=torch.float64)
    reference = torch.stack([40 * torch.sin(torch.pi * s), 30 * s**2], -1)[None]
    stream = torch.cat([reference[0, :1].expand(20, D), reference[0]], 0) + 0.1
    rows_t = run_stream(stream, reference, X)
    found_at = None
    for t, rows in enumerate(rows_t):
        m = streaming_dtw_match(rows, torch.tensor([t + 1]), 2 * X / 3, 24 * X / 30, X * 2 * 8.0**2)
        if bool(m.found[0, 0]):
            found_at = t
            assert 0 <= t - int(m.start[0, 0]) < X
            assert int(m.end[0, 0]) > 24
            break
    assert found_at is not None
    assert abs(int(m.start[0, 0]) - 20) <= 2
    # with the window starting later than that onset no match starting earlier may be reported
    later = streaming_dtw_match(rows_t[found_at], torch.tensor([found_at + 1]), 20, 24, 3840,
                                min_start=torch.tensor([25]))
    assert torch.all(~later.found | (later.start >= 25))


def test_soft_rows_approach_hard_and_onset_is_differentiable():
    g = torch.Generator().manual_seed(5)
    X, N, D = 6, 10, 2
    reference = torch.cumsum(torch.randn(2, N, D, generator=g, dtype=torch.float64), 1)
    stream = torch.cumsum(torch.randn(15, D, generator=g, dtype=torch.float64), 0)
    hard = run_stream(stream, reference, X)[-1]
    soft = run_stream(stream, reference, X, gamma=1e-3)[-1]
    real = hard < BIG / 2
    torch.testing.assert_close(soft[real], hard[real], rtol=1e-6, atol=1e-2)
    gamma = torch.tensor(2.0, dtype=torch.float64, requires_grad=True)
    rows = run_stream(stream, reference, X, gamma=gamma)[-1]
    onset = soft_streaming_dtw_onset(rows, torch.tensor([15]), gamma, r1=2, r2=3)
    assert torch.all(onset.found)
    assert torch.all((onset.start >= 15 - X) & (onset.start <= 15 - 1 - 2))
    onset.start.sum().backward()
    assert torch.isfinite(gamma.grad) and gamma.grad != 0


def test_invalid_sample_leaves_rows_untouched():
    rows = torch.rand(2, 1, 4, 5)
    reference = torch.rand(1, 5, 2)
    new = streaming_dtw_update(rows, torch.rand(2, 2), reference, torch.tensor([0, 1]),
                               valid=torch.tensor([False, True]))
    assert torch.equal(new[0], rows[0]) and not torch.equal(new[1], rows[1])


def test_spring_row_is_unwindowed_subsequence_dtw():
    from torchmotion.functional.streaming_dtw import spring_update

    g = torch.Generator().manual_seed(7)
    N, D = 10, 2
    reference = torch.cumsum(torch.randn(1, N, D, generator=g, dtype=torch.float64), 1)
    stream = torch.cumsum(torch.randn(18, D, generator=g, dtype=torch.float64), 0)
    row = torch.full((1, 1, N), BIG, dtype=torch.float64)
    start = torch.zeros(1, 1, N, dtype=torch.long)
    for t in range(len(stream)):
        row, start = spring_update(row, start, stream[t][None], reference, torch.tensor([t]))
        ref_row, ref_start = window_dtw(stream[: t + 1].numpy(), reference[0].numpy())  # window = whole stream
        np.testing.assert_allclose(row[0, 0].numpy(), ref_row, rtol=1e-12)
        np.testing.assert_array_equal(start[0, 0].numpy(), ref_start)
