"""Staggered SPRING rows (fused update, offsets, live columns) against K generic SPRING rows restarted in turn."""

from __future__ import annotations

import pytest
import torch

import torchmotion.functional.staggered_live as module  # (the large-batch update: the tests spy on it)
from torchmotion.functional import streaming_dtw
from torchmotion.functional.staggered_dtw import (
    NO_LIVE_COLUMN,
    staggered_advance,
    staggered_match,
    staggered_tables,
    staggered_update,
    start_dtype,
)
from torchmotion.functional.streaming_dtw import BIG, spring_match, spring_update

_ROW_WIDTHS = module._row_widths  # (the tests spy on the module's)


def _window(rows):
    """Where large-batch rows are defined (invariant (R) of ``staggered_live``): each row's window, columns
    ``[0, min(N + 1, w + LOOKAHEAD))`` for its recorded live width ``w``, and its trailing column; the other cells
    are uninitialised memory and are compared nowhere (only the update and the rule read the rows, on windows)."""
    N1 = rows.shape[-1]
    width = _ROW_WIDTHS(rows[..., -1], N1)
    col = torch.arange(N1)
    return (col < (width + module.LOOKAHEAD).clamp(max=N1)[..., None]) | (col == N1 - 1)


def _same_bits(a, b):
    """Bit for bit equal, uninitialised cells (any bits, NaN) included: what a copy must give."""
    kind = {1: torch.uint8, 2: torch.int16, 4: torch.int32, 8: torch.int64}[a.element_size()]
    return a.dtype == b.dtype and torch.equal(a.view(kind), b.view(kind))


def _generic_staggered(rows, start, sample, reference, mask, index, X, every, valid):
    """K SPRING rows restarted in turn with the generic spring_update (absolute starts): the reference."""
    K = rows.shape[-2]
    hit = torch.arange(K) * every == torch.remainder(index, X)[:, None]
    if valid is not None:  # a skipped sample restarts nothing
        hit = hit & valid[:, None]
    rows = torch.where(hit[:, None, :, None], BIG, rows)
    return spring_update(rows, start, sample, reference, index, mask, valid)


def _restarts(index, X, every, K):
    """The last restart index of each row after the sample ``index``: (B,) -> (B, 1, K, 1)."""
    k = torch.arange(K)
    return (index[:, None] - torch.remainder(index[:, None] - k * every, X))[:, None, :, None]


def _check_invariants(rows, start, g_rows, g_start, restart, lengths, r3, dead):
    """(E) exact below r3 (value and absolute start; such a cell lies in its row's window), (F) S >= min(G, dead)
    and (W) the recorded live widths, on the windows (R) (large batches: the whole rows otherwise)."""
    N = g_rows.shape[-1]
    window = _window(rows) if dead != float("inf") else torch.ones(rows.shape, dtype=torch.bool)
    for m, n in enumerate(lengths):  # the real reference samples (padding holds no path)
        s, g, w = rows[:, m, :, :n], g_rows[:, m, :, :n], window[:, m, :, :n]
        live = g < r3
        assert torch.all(w[live])
        assert torch.equal(s[live], g[live])
        assert torch.equal((start[:, m, :, :n].long() + restart[:, 0])[live], g_start[:, m, :, :n][live])
        assert torch.all(s[w] >= torch.minimum(g, torch.tensor(dead, dtype=g.dtype))[w])
    trailing = rows[..., N]
    assert torch.all(trailing >= BIG)
    if dead == float("inf"):  # every column updated: exact everywhere, no live width recorded
        return
    width = _ROW_WIDTHS(trailing, N + 1)
    col = torch.arange(N + 1)
    assert torch.all(rows[(col >= width[..., None] - 1) & (width[..., None] <= N) & window] >= dead)


def _problem(dtype):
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
    return reference, mask, lengths, walk, X, every


@pytest.mark.parametrize("start_type", [torch.long, torch.uint8])  # uint8: the predictor's staggered state
@pytest.mark.parametrize("many_cells", [False, True])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_staggered_update_and_match_equal_generic_spring_rows(dtype, many_cells, start_type, monkeypatch):
    widths = []
    if many_cells:  # the large-batch path (rows grouped by live columns, copied once)
        monkeypatch.setattr(streaming_dtw, "_MANY_CELLS", 0)
        row_widths = module._row_widths
        monkeypatch.setattr(module, "_row_widths", lambda *a: widths.append(row_widths(*a)) or widths[-1])
    reference, mask, lengths, walk, X, every = _problem(dtype)
    (B, T, _), (M, N, _) = walk.shape, reference.shape
    r1, r2, r3 = 2 * X / 3, 0.4 * X, 1e3
    # large batches skip the columns where every path costs at least dead = 1.1 r3: cells below r3 are exact
    fused = staggered_tables(reference, mask, X, every, r1, r2, r3 if many_cells else None)
    dead = 1.1 * r3 if many_cells else float("inf")
    K = X // every
    rows, start = torch.full((B, M, K, N + 1), BIG, dtype=dtype), torch.zeros(B, M, K, N + 1, dtype=start_type)
    rows[..., -1] = NO_LIVE_COLUMN
    g_rows, g_start = rows[..., :N].clone(), start[..., :N].long()
    min_start = torch.tensor([0, 0, 20, 35, 0, 0, 0])
    found = 0
    count = torch.zeros(B, dtype=torch.long)  # samples consumed: a skipped sample does not advance the index
    for t in range(T):
        index = count
        valid = None if t % 4 else torch.tensor([True, False, True, True, t % 8 == 0, True, True])
        before = rows.clone(), start.clone()
        some = torch.tensor([4, 0, 2])  # only these streams, in any order: the others copied, these advanced alike
        got = staggered_advance(rows, start, walk[some, t], index[some], fused, some)
        alone = staggered_update(rows[some], start[some], walk[some, t], index[some], fused)
        rest = torch.ones(B, dtype=torch.bool).index_fill_(0, some, False)
        assert _same_bits(got[0][rest], rows[rest]) and _same_bits(got[1][rest], start[rest])
        exact = alone[0][..., :N] < r3
        if many_cells:  # cells outside the windows are undefined (R): the same windows, exact cells in them
            assert torch.equal(_window(got[0][some]), _window(alone[0]))
            exact &= _window(alone[0])[..., :N]
        assert torch.equal(got[0][some][..., :N][exact], alone[0][..., :N][exact])
        assert torch.equal(got[1][some][..., :N][exact], alone[1][..., :N][exact])
        defined = _window(got[0][some])[..., :N] if many_cells else torch.ones_like(exact)
        assert torch.all(got[0][some][..., :N][~exact & defined] >= r3)
        old = rows, start
        rows, start = staggered_update(rows, start, walk[:, t], index, fused, valid)
        assert _same_bits(old[0], before[0]) and _same_bits(old[1], before[1])  # inputs not modified
        assert start.dtype == start_type
        if valid is not None:  # skipped streams: untouched
            assert _same_bits(rows[~valid], before[0][~valid]) and _same_bits(start[~valid], before[1][~valid])
        g_rows, g_start = _generic_staggered(g_rows, g_start, walk[:, t], reference, mask, index, X, every, valid)
        count = index + 1 if valid is None else index + valid.long()  # the next sample's index
        _check_invariants(rows, start, g_rows, g_start, _restarts(count - 1, X, every, K), lengths, r3, dead)
        cheap = (rows < r3) & _window(rows) if many_cells else rows < r3  # (other starts: undefined)
        assert torch.all(start[..., :N][cheap[..., :N]] < X)
        k = torch.div(torch.remainder(count, X), every, rounding_mode="floor")
        pick = k.view(-1, 1, 1, 1).expand(B, M, 1, N)
        ref = spring_match(g_rows.gather(2, pick)[:, :, 0], g_start.gather(2, pick)[:, :, 0], count - 1, X, r1, r2,
                           r3, min_start)
        cost, best_model = torch.where(ref.found, ref.cost, BIG).min(-1)
        hit = cost < r3
        ref_start = ref.start.gather(-1, best_model[:, None])[:, 0]
        # large batches: only the columns below the recorded live widths read (the others may be undefined, (R))
        best, st, model = staggered_match(rows, start, count, min_start, fused, live=many_cells)
        if not many_cells:
            for got_m, full in zip(staggered_match(rows, start, count, min_start, fused, some), (best, st, model)):
                assert torch.equal(got_m, full[some])  # a subset of the streams, in any order: their results alone
        results = [(best, st, model, torch.arange(B)),
                   (*staggered_match(rows, start, count, min_start, fused, some, live=many_cells), some)]
        for best, st, model, which in results:
            h = hit[which]
            assert torch.equal(best < r3, h)
            assert torch.equal(best[h], cost[which][h])
            assert torch.equal(model[h], best_model[which][h])
            assert torch.equal(st[h], ref_start[which][h])
        found += int(hit.sum())
    assert found > 10
    if many_cells:  # the skipped columns were exercised
        every_width = torch.cat([w.flatten() for w in widths])
        assert every_width.min() < N - 5 and every_width.max() <= N + 1


@pytest.mark.parametrize("lookahead", [0, module.LOOKAHEAD])
def test_staggered_live_columns_follow_a_replayed_reference(lookahead, monkeypatch):
    """Streams that replay a steep reference: the cheap paths form a narrow band that moves one column a sample,
    so the live columns grow at their frontier every sample; with no lookahead every growth recomputes the row."""
    monkeypatch.setattr(streaming_dtw, "_MANY_CELLS", 0)
    monkeypatch.setattr(module, "LOOKAHEAD", lookahead)
    widths, recomputed = [], []
    row_widths, advance = module._row_widths, module._advance_pairs
    monkeypatch.setattr(module, "_row_widths", lambda *a: widths.append(row_widths(*a)) or widths[-1])

    def spy(*args):  # the pairs advanced on every column after their band outgrew the window
        if args[2] == N + 1:
            recomputed.append(args[1].numel())
        return advance(*args)

    monkeypatch.setattr(module, "_advance_pairs", spy)
    g = torch.Generator().manual_seed(2)
    N, D, X, every, T = 60, 2, 12, 4, 90
    s = torch.arange(N, dtype=torch.float64)
    reference = torch.stack([torch.stack([8 * s, 3 * s], -1), torch.stack([-6 * s, 5 * s], -1)])  # (2, N, D)
    reference[1, :10] = reference[1, 0]  # a plateau: a path that starts there runs along it in one sample
    mask = torch.ones(2, N, dtype=torch.bool)
    steps = [1.0, 0.5, 1.5, 1.0]
    # each stream plays the first 24 reference samples over and over
    walk = torch.stack([reference[b % 2, (torch.arange(T) * v).long() % 24] for b, v in enumerate(steps)])
    walk = walk + 0.5 * torch.randn(walk.shape, generator=g, dtype=torch.float64)
    walk[3, 40:60] = 1e3  # far from both references (no live column), then on the plateau: the live columns jump
    walk[3, 60:] = reference[1, 0]
    B = len(steps)
    r1, r2, r3 = 2 * X / 3, 0.4 * X, 5e2
    fused = staggered_tables(reference, mask, X, every, r1, r2, r3)
    K = X // every
    rows, start = torch.full((B, 2, K, N + 1), BIG, dtype=torch.float64), torch.zeros(B, 2, K, N + 1, dtype=torch.uint8)
    rows[..., -1] = NO_LIVE_COLUMN
    g_rows, g_start = rows[..., :N].clone(), start[..., :N].long()
    never = torch.zeros(B, dtype=torch.long)
    found = 0
    for t in range(T):
        index = torch.full((B,), t)
        rows, start = staggered_update(rows, start, walk[:, t], index, fused)
        g_rows, g_start = _generic_staggered(g_rows, g_start, walk[:, t], reference, mask, index, X, every, None)
        _check_invariants(rows, start, g_rows, g_start, _restarts(index, X, every, K), [N, N], r3, 1.1 * r3)
        count = index + 1
        k = torch.div(torch.remainder(count, X), every, rounding_mode="floor")
        pick = k.view(-1, 1, 1, 1).expand(B, 2, 1, N)
        ref = spring_match(g_rows.gather(2, pick)[:, :, 0], g_start.gather(2, pick)[:, :, 0], count - 1, X, r1, r2,
                           r3, never)
        cost, best_model = torch.where(ref.found, ref.cost, BIG).min(-1)
        best, st, model = staggered_match(rows, start, count, never, fused, live=True)
        hit = cost < r3
        assert torch.equal(best < r3, hit) and torch.equal(best[hit], cost[hit])
        assert torch.equal(st[hit], ref.start.gather(-1, best_model[:, None])[:, 0][hit])
        found += int(hit.sum())
    assert found > 10
    every_width = torch.stack(widths)
    assert every_width.max() < N // 2 and len(set(every_width.flatten().tolist())) > 10  # a band, not the row
    assert len(recomputed) > (T // 2 if lookahead == 0 else 0)  # bands that outgrew their window: recomputed
    assert int(every_width[59].view(B, 2, K)[3].max()) == 1 and int(every_width[61].view(B, 2, K)[3, 1].max()) > 9


def _split_sorted(sorted_windows, overhead):
    """The groups on the sorted windows, ``(begin, end, window)`` (the rule of ``_split``, row by row)."""
    end, top = sorted_windows.shape[0], int(sorted_windows[-1])
    ranks = torch.arange(1, end + 1)
    groups = []
    while True:
        best, at = (top - sorted_windows[:end]).mul_(ranks[:end]).max(0)
        if int(best) <= overhead:
            return groups + [(0, end, top)]
        at = int(at)
        groups.append((at + 1, end, top))
        end, top = at + 1, int(sorted_windows[at])


def test_groups_cover_the_rows_at_their_windows():
    g = torch.Generator().manual_seed(0)
    for n, overhead in ((1, 0), (50, 0), (400, 30), (400, 10**9), (300, 200)):
        windows = torch.randint(1, 200, (n,), generator=g)
        if n == 300:  # few values, many ties
            windows = 1 + 40 * torch.randint(0, 5, (n,), generator=g)
        groups = module._split(torch.bincount(windows, minlength=200), overhead)
        covered = torch.zeros(n, dtype=torch.long)
        for low, width in groups:
            inside = (windows > low) & (windows <= width)
            assert inside.any() and int(windows[inside].max()) == width  # every row at least its window
            covered += inside
        assert torch.all(covered == 1)
        cells = sum(int(((windows > low) & (windows <= width)).sum()) * width for low, width in groups)
        assert cells <= n * int(windows.max()) and (overhead < 10**9 or len(groups) == 1)
        if overhead == 0 and n > 1:
            assert len(groups) > 1 and cells < n * int(windows.max())
        # the same groups as the rule applied row by row to the sorted windows
        ordered = torch.sort(windows).values
        reference = [(width, end - begin) for begin, end, width in _split_sorted(ordered, overhead)]
        assert reference == [(width, int(((windows > low) & (windows <= width)).sum())) for low, width in groups]


def test_offsets_fit_their_dtype():
    assert start_dtype(30) == torch.uint8 and start_dtype(256) == torch.uint8 and start_dtype(257) == torch.int16
    reference = torch.zeros(2, 5, 1)
    fused = staggered_tables(reference, None, 12, 4, 8.0, 1.0, 10.0)
    offset = fused.first_offset.view(12, 3).long()
    p, k = torch.arange(12)[:, None], torch.arange(3)
    assert torch.equal(offset, (p - 4 * k) % 12) and torch.all(offset[fused.restart_rows] == 0)


def test_advance_without_streams_copies_the_rows():
    reference = torch.cumsum(torch.ones(2, 6, 1), 1)
    fused = staggered_tables(reference, None, 12, 4, 8.0, 1.0, 10.0)
    rows, start = torch.rand(3, 2, 3, 7), torch.randint(0, 12, (3, 2, 3, 7), dtype=torch.uint8)
    new_rows, new_start = staggered_advance(rows, start, torch.zeros(0, 1), torch.zeros(0, dtype=torch.long), fused,
                                            torch.zeros(0, dtype=torch.long))
    assert torch.equal(new_rows, rows) and torch.equal(new_start, start)
    assert new_rows.data_ptr() != rows.data_ptr() and new_start.data_ptr() != start.data_ptr()  # new tensors


@pytest.mark.parametrize("lookahead", [0, module.LOOKAHEAD])
def test_advance_records_each_advanced_rows_live_width(lookahead, monkeypatch):
    """Every advanced row's trailing column records 1 + the last column below ``dead`` in any row of its (stream,
    model) pair (brute force over the whole rows; with no lookahead the bands outgrow their windows: those rows recomputed, their widths written again);
    the other streams' rows are copied unchanged. Pairs without a live column whose new sample costs at least
    ``dead`` on their model's first sample are left as they are (and still record their width)."""
    monkeypatch.setattr(module, "LOOKAHEAD", lookahead)
    advanced = []
    advance = module._advance_pairs
    monkeypatch.setattr(module, "_advance_pairs", lambda *a: advanced.append(a[1]) or advance(*a))
    reference, mask, lengths, walk, X, every = _problem(torch.float64)
    B, T = walk.shape[0], walk.shape[1]
    r3 = 4.0
    fused = staggered_tables(reference, mask, X, every, 2 * X / 3, 0.4 * X, r3)
    K, N = X // every, reference.shape[1]
    rows = torch.full((B, 3, K, N + 1), BIG, dtype=torch.float64)
    rows[..., -1] = NO_LIVE_COLUMN
    start = torch.zeros(B, 3, K, N + 1, dtype=torch.uint8)
    count = torch.zeros(B, dtype=torch.long)
    g = torch.Generator().manual_seed(5)
    live_rows = left_out = 0
    for t in range(T):
        streams = (torch.rand(B, generator=g) < 0.7).nonzero()[:, 0]
        advanced.clear()
        new_rows, new_start = staggered_advance(rows, start, walk[streams, t], count[streams], fused, streams)
        left_out += 3 * streams.numel() - len(set(torch.cat(advanced).tolist()) if advanced else ())
        kept = torch.ones(B, dtype=torch.bool).index_fill_(0, streams, False)
        assert _same_bits(new_rows[kept], rows[kept]) and _same_bits(new_start[kept], start[kept])
        cells = new_rows[streams, ..., :N]
        live = (cells < fused.dead) & _window(new_rows[streams])[..., :N]  # (outside the windows: undefined, (R))
        last = torch.where(live, torch.arange(1, N + 1, dtype=torch.float64), 0.0).amax(-1)
        pair_last = last.amax(-1, keepdim=True).expand_as(last)  # the last live column in any row of the pair
        assert torch.equal(new_rows[streams, ..., N], (module._CAP - (pair_last + 1)) * BIG)
        live_rows += int((last > 0).sum())
        rows, start = new_rows, new_start
        count.index_add_(0, streams, torch.ones_like(streams))
    assert live_rows > 50 and left_out > 50


def test_advance_forgets_rows_and_keeps_the_others(monkeypatch):
    """Forgotten streams come back empty (their window, the first ``1 + LOOKAHEAD`` columns, ``BIG``; no live width
    recorded; the other cells undefined, (R)), the streams neither advanced nor forgotten keep their rows, and the
    advanced rows decide alike: below ``r3`` the cells (values and starts) and every live width equal those of the
    copying update, whose new rows start as a copy of the input."""
    # (the new rows' uninitialised memory poisoned: what the update must write is checked)
    monkeypatch.setattr(module, "_empty_like",
                        lambda t: torch.full_like(t, float("nan") if t.is_floating_point() else 99))
    reference, mask, lengths, walk, X, every = _problem(torch.float64)
    B, T, N = walk.shape[0], walk.shape[1], reference.shape[1]
    r3 = 4.0
    fused = staggered_tables(reference, mask, X, every, 2 * X / 3, 0.4 * X, r3)
    rows = torch.full((B, 3, X // every, N + 1), BIG, dtype=torch.float64)
    rows[..., -1] = NO_LIVE_COLUMN
    start = torch.zeros(rows.shape, dtype=torch.uint8)
    count = torch.zeros(B, dtype=torch.long)
    g = torch.Generator().manual_seed(7)
    forgotten = kept_streams = live = 0
    for t in range(T):
        advance = torch.rand(B, generator=g) < 0.6
        forget = ~advance & (torch.rand(B, generator=g) < 0.7)
        streams = advance.nonzero()[:, 0]
        before = rows.clone(), start.clone()
        copied = staggered_advance(rows, start, walk[streams, t], count[streams], fused, streams)
        new_rows, new_start = staggered_advance(rows, start, walk[streams, t], count[streams], fused, streams, forget)
        assert _same_bits(rows, before[0]) and _same_bits(start, before[1])  # inputs not modified
        assert torch.all(new_rows[forget][..., : 1 + module.LOOKAHEAD] == BIG)
        assert torch.all(new_rows[forget][..., -1] == NO_LIVE_COLUMN)
        kept = ~advance & ~forget
        assert _same_bits(new_rows[kept], rows[kept]) and _same_bits(new_start[kept], start[kept])
        window = _window(new_rows[streams])
        assert torch.equal(window, _window(copied[0][streams]))
        exact = (copied[0][streams] < r3) & window
        live += int(exact.sum())
        assert torch.equal((new_rows[streams] < r3) & window, exact)
        assert torch.equal(new_rows[streams][exact], copied[0][streams][exact])
        assert torch.equal(new_start[streams][exact], copied[1][streams][exact])
        assert torch.equal(new_rows[streams][..., N], copied[0][streams][..., N])  # the same live widths
        forgotten, kept_streams = forgotten + int(forget.sum()), kept_streams + int(kept.sum())
        # go on from the forgetting update: a forgotten stream restarts from empty rows, as after reset_rows
        rows, start = new_rows, new_start
        count.index_add_(0, streams, torch.ones_like(streams))
    assert forgotten > 20 and kept_streams > 10 and live > 50
