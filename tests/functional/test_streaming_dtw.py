"""Streaming subsequence DTW: exact against recomputing the windowed DTW from scratch (NumPy float64)."""

from __future__ import annotations

import numpy as np
import pytest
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


def _generic_staggered(rows, start, sample, reference, mask, index, X, every, valid):
    """K SPRING rows restarted in turn with the generic spring_update (the reference for the fused update)."""
    from torchmotion.functional.streaming_dtw import spring_update

    K = rows.shape[-2]
    hit = torch.arange(K) * every == torch.remainder(index, X)[:, None]
    if valid is not None:  # a skipped sample restarts nothing
        hit = hit & valid[:, None]
    rows = torch.where(hit[:, None, :, None], BIG, rows)
    return spring_update(rows, start, sample, reference, index, mask, valid)


@pytest.mark.parametrize("start_dtype", [torch.long, torch.int32])  # int32: the predictor's staggered state
@pytest.mark.parametrize("many_cells", [False, True])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_staggered_update_and_match_equal_generic_spring_rows(dtype, many_cells, start_dtype, monkeypatch):
    import torchmotion.functional.streaming_dtw as module
    from torchmotion.functional.streaming_dtw import (
        spring_match,
        staggered_match,
        staggered_tables,
        staggered_update,
    )

    widths = []
    if many_cells:  # the update's path for large batches (fewest passes over memory, only live columns)
        monkeypatch.setattr(module, "_MANY_CELLS", 0)
        live_width = module._live_width
        monkeypatch.setattr(module, "_live_width", lambda *a: widths.append(live_width(*a)) or widths[-1])
    g = torch.Generator().manual_seed(11)
    M, N, D, X, every, B = 3, 40, 2, 12, 4, 7
    lengths = [40, 31, 22]
    reference = torch.cumsum(torch.randn(M, N, D, generator=g, dtype=torch.float64), 1).to(dtype)
    reference[2] = reference[2].round()  # integer costs: exact ties between paths
    reference[0, 5:12] = reference[0, 5]  # a plateau: equal diagonal and vertical arrivals
    reference[1, 4:9] = reference[1, 4]  # plateaus: equal neighbours at the first admissible end and later
    reference[1, 20:25] = reference[1, 20]
    mask = torch.arange(N) < torch.tensor(lengths)[:, None]
    reference = torch.where(mask[..., None], reference, torch.zeros_like(reference))
    # streams that rest on a reference sample (exact ties), replay a reference, and wander
    T = 70
    walk = torch.cumsum(0.5 * torch.randn(B, T, D, generator=g, dtype=torch.float64), 1).to(dtype)
    walk[0, :15] = reference[0, 0]
    walk[0, 15:55] = reference[0]
    walk[1, 10:41] = reference[1, :31] + 0.1
    walk[2] = walk[2].round()
    walk[3, 5:40] = reference[2, :35] + torch.randint(-1, 2, (35, D), generator=g).to(dtype)
    for b, last in ((5, 4), (6, 20)):  # replay reference 1 (two samples a step) onto a plateau and hold it
        walk[b, :20] = reference[1, 0]
        walk[b, 20 : 20 + last // 2 + 1] = reference[1, : last + 1 : 2]
        walk[b, 20 + last // 2 + 1 :] = reference[1, last]
    r1, r2, r3 = 2 * X / 3, 0.4 * X, 1e3
    # large batches skip the columns where every path costs at least dead = 1.1 r3: cells below r3 are exact
    fused = staggered_tables(reference, mask, X, every, r1, r2, r3 if many_cells else None)
    K = X // every
    rows, start = torch.full((B, M, K, N + 1), BIG, dtype=dtype), torch.zeros(B, M, K, N + 1, dtype=start_dtype)
    g_rows, g_start = rows[..., :N].clone(), start[..., :N].long()
    min_start = torch.tensor([0, 0, 20, 35, 0, 0, 0])
    found = 0
    for t in range(T):
        index = torch.full((B,), t)
        valid = None if t % 4 else torch.tensor([True, False, True, True, t % 8 == 0, True, True])
        some = torch.tensor([4, 0, 2])  # only these streams, in any order: their rows alone, bit for bit
        for v in (None, None if valid is None else valid[some]):
            got = staggered_update(rows, start, walk[some, t], index[some], fused, v, some)
            want = staggered_update(rows[some], start[some], walk[some, t], index[some], fused, v)
            assert torch.equal(got[0], want[0]) and torch.equal(got[1], want[1])
        rows, start = staggered_update(rows, start, walk[:, t], index, fused, valid)
        assert start.dtype == start_dtype
        g_rows, g_start = _generic_staggered(g_rows, g_start, walk[:, t], reference, mask, index, X, every, valid)
        for m, n in enumerate(lengths):  # identical on every real reference sample (padding holds no path)
            live = g_rows[:, m, :, :n] < (r3 if many_cells else float("inf"))
            assert torch.equal(rows[:, m, :, :n][live], g_rows[:, m, :, :n][live])
            assert torch.equal(start[:, m, :, :n][live].long(), g_start[:, m, :, :n][live])
            assert torch.all(rows[:, m, :, :n][~live] >= r3)
        assert torch.all(rows[..., N] == BIG)
        count = index + 1
        k = torch.div(torch.remainder(count, X), every, rounding_mode="floor")
        pick = k.view(-1, 1, 1, 1).expand(B, M, 1, N)
        ref = spring_match(g_rows.gather(2, pick)[:, :, 0], g_start.gather(2, pick)[:, :, 0], count - 1, X, r1, r2,
                           r3, min_start)
        cost, best_model = torch.where(ref.found, ref.cost, BIG).min(-1)
        best, st, model = staggered_match(rows, start, count, min_start, fused)
        some = torch.tensor([4, 0, 2])  # a subset of the streams, in any order: their results alone
        for got, full in zip(staggered_match(rows, start, count, min_start, fused, some), (best, st, model)):
            assert torch.equal(got, full[some])
        hit = cost < r3
        assert torch.equal(best < r3, hit)
        assert torch.equal(best[hit], cost[hit])
        assert torch.equal(model[hit], best_model[hit])
        assert torch.equal(st[hit].long(), ref.start.gather(-1, best_model[:, None])[:, 0][hit])
        found += int(hit.sum())
    assert found > 10
    if many_cells:  # the skipped columns were exercised
        assert min(widths) < N - 5 and max(widths) <= N + 1


def test_staggered_live_columns_follow_a_replayed_reference(monkeypatch):
    """Streams that replay a steep reference: the cheap paths form a narrow band that moves one column a sample,
    so the large-batch update's live columns grow at their frontier every sample."""
    import torchmotion.functional.streaming_dtw as module
    from torchmotion.functional.streaming_dtw import spring_match, staggered_match, staggered_tables, staggered_update

    monkeypatch.setattr(module, "_MANY_CELLS", 0)
    widths = []
    live_width = module._live_width
    monkeypatch.setattr(module, "_live_width", lambda *a: widths.append(live_width(*a)) or widths[-1])
    g = torch.Generator().manual_seed(2)
    N, D, X, every, T = 60, 2, 12, 4, 90
    s = torch.arange(N, dtype=torch.float64)
    reference = torch.stack([torch.stack([8 * s, 3 * s], -1), torch.stack([-6 * s, 5 * s], -1)])  # (2, N, D)
    mask = torch.ones(2, N, dtype=torch.bool)
    steps = [1.0, 0.5, 1.5, 1.0]
    # each stream plays the first 24 reference samples over and over
    walk = torch.stack([reference[b % 2, (torch.arange(T) * v).long() % 24] for b, v in enumerate(steps)])
    walk = walk + 0.5 * torch.randn(walk.shape, generator=g, dtype=torch.float64)
    B = len(steps)
    r1, r2, r3 = 2 * X / 3, 0.4 * X, 5e2
    fused = staggered_tables(reference, mask, X, every, r1, r2, r3)
    K = X // every
    rows, start = torch.full((B, 2, K, N + 1), BIG, dtype=torch.float64), torch.zeros(B, 2, K, N + 1, dtype=torch.long)
    start[..., -1] = -1
    g_rows, g_start = rows[..., :N].clone(), start[..., :N].clone()
    never = torch.zeros(B, dtype=torch.long)
    found = 0
    for t in range(T):
        index = torch.full((B,), t)
        rows, start = staggered_update(rows, start, walk[:, t], index, fused)
        g_rows, g_start = _generic_staggered(g_rows, g_start, walk[:, t], reference, mask, index, X, every, None)
        live = g_rows < r3
        assert torch.equal(rows[..., :N][live], g_rows[live]) and torch.equal(start[..., :N][live], g_start[live])
        assert torch.all(rows[..., :N][~live] >= r3)
        count = index + 1
        k = torch.div(torch.remainder(count, X), every, rounding_mode="floor")
        pick = k.view(-1, 1, 1, 1).expand(B, 2, 1, N)
        ref = spring_match(g_rows.gather(2, pick)[:, :, 0], g_start.gather(2, pick)[:, :, 0], count - 1, X, r1, r2,
                           r3, never)
        cost, best_model = torch.where(ref.found, ref.cost, BIG).min(-1)
        best, st, model = staggered_match(rows, start, count, never, fused)
        hit = cost < r3
        assert torch.equal(best < r3, hit) and torch.equal(best[hit], cost[hit])
        assert torch.equal(st[hit].long(), ref.start.gather(-1, best_model[:, None])[:, 0][hit])
        found += int(hit.sum())
    assert found > 10
    assert max(widths) < N // 2 and len(set(widths)) > 10  # a band that moves with the replay, not the whole row
