"""Streaming onset rows against recomputing the windowed DTW (``functional.dtw``) on paper-like recordings.

At every evaluation (every 10 samples) the paper recomputes a DTW of the last X = 30 samples against each
model's mean with a free start along the window and a free end along the reference, and applies the
r1/r2/r3 rule to its last row. Here the same rule runs on the streaming rows:

* ``staggered`` (default) and ``window`` must give *identical* decisions, starts and costs (they hold exactly
  the windowed DTW's last row; only exact ties between equal-cost paths could pick different starts, and
  none occur on these float64 data).
* ``spring`` (one row) differs exactly where the globally best path into the matched cell starts before
  the window: SPRING then has no in-window path there while the window DTW reports a worse one that
  starts inside it. The test counts these differences and checks that every one is of that kind.
"""

from __future__ import annotations

import copy

import pytest
import torch

from tests.online.helpers import motion_recordings, paper_like_database
from torchmotion.functional import streaming_dtw
from torchmotion.functional.dtw import dtw, local_minima
from torchmotion.functional.staggered_dtw import LOOKAHEAD, NO_LIVE_COLUMN
from torchmotion.functional.streaming_dtw import BIG
from torchmotion.online import MotionPredictor, OnlineConfig
from torchmotion.online.onset import detect_onset, init_rows, update_rows


#: The onset rule's tolerance here: q = 16 deg, not the study's 8. These tests check that the row variants decide
#: alike, which needs matches to compare; how many onsets the study's rule finds is the evaluation's business.
#: On paper_like (seed 0, database of every subject) the best window at a labelled onset deviates from the model
#: mean by a median 8.5 deg per joint (quantiles 10/90 %: 2.8 / 17.7; the arm's posture alone spreads 17 deg over
#: the trials of one subject, as the real subject's 17.7): 46 % of the onsets lie under 8 deg, 86 % under 16.
RULE = {"q_deg": 16.0, "q_spread": None}  # (q in degrees: q_spread None)


def recompute(tables, window_values, cfg):
    """The paper's rule on freshly computed windowed DTWs: (found (B,), start offset (B,), cost (B,))."""
    r3 = cfg.r3(tables.n_joints, tables.joint_spread)
    best = torch.full((window_values.shape[0],), BIG, dtype=torch.float64)
    start = torch.zeros(window_values.shape[0], dtype=torch.long)
    for m in range(tables.n_models):
        ref = tables.reference[m, tables.reference_mask[m]]
        res = dtw(window_values, ref.expand(window_values.shape[0], -1, -1), open_begin=True, open_end=True,
                  along=("query", "reference"))
        X = window_values.shape[1]
        j = torch.arange(ref.shape[0])
        ok = local_minima(res.end_costs) & (j > cfg.r2) & ((X - 1) - res.end_starts > cfg.r1) & (res.end_costs < r3)
        cost = torch.where(ok, res.end_costs, torch.full_like(res.end_costs, BIG))
        c, k = cost.min(-1)
        better = c < best
        best = torch.where(better, c, best)
        start = torch.where(better, res.end_starts.gather(-1, k[:, None])[:, 0], start)
    return best < r3, start, best


@pytest.mark.parametrize("variant", ["few_cells", "many_cells", "generic"])
def test_streaming_onsets_equal_recomputed_window(variant, monkeypatch):
    if variant == "many_cells":  # the staggered update's large-batch path (only the columns where a path may be live)
        monkeypatch.setattr(streaming_dtw, "_MANY_CELLS", 0)
    # every end admissible (r2 < 0): the staggered rows without the fused tables (SPRING rows, offsets converted)
    rule = {"r2_fraction": -0.1} if variant == "generic" else {}
    data, database = paper_like_database("ppca")
    recs = motion_recordings(data)[::12][:4]
    T = min(min(r.values.shape[0] for r in recs), 700)
    Y = torch.stack([r.values[:T] for r in recs]).double()
    B = Y.shape[0]
    modes = {name: OnlineConfig(onset_rows=name, **RULE, **rule) for name in ("staggered", "window", "spring")}
    tables = MotionPredictor(database, OnlineConfig(onset_posture="absolute")).tables  # the rows read raw samples
    rows = {name: init_rows(tables, cfg, B) for name, cfg in modes.items()}
    never = torch.zeros(B, dtype=torch.long)
    every = modes["window"].every
    X = modes["window"].window
    n_eval = n_found = 0
    spring_diff = spring_explained = 0
    for t in range(T):
        index = torch.full((B,), t, dtype=torch.long)
        upd = torch.ones(B, dtype=torch.bool)
        for name, cfg in modes.items():
            rows[name] = update_rows(tables, cfg, *rows[name], Y[:, t], index, upd, None)
        count = index + 1
        if t + 1 < X or (t + 1) % every:
            continue
        found, offset, cost = recompute(tables, Y[:, t + 1 - X : t + 1], modes["window"])
        ref_start = offset + (t + 1 - X)
        dec = {name: detect_onset(tables, cfg, *rows[name], count, never, upd, None) for name, cfg in modes.items()}
        for name in ("staggered", "window"):
            assert torch.equal(dec[name].detected, found), (name, t)
            assert torch.equal(dec[name].start.long()[found], ref_start[found]), (name, t)
            torch.testing.assert_close(dec[name].cost[found], cost[found])
        n_eval += B
        n_found += int(found.sum())
        differ = (dec["spring"].detected != found) | (found & (dec["spring"].start.long() != ref_start))
        for b in torch.nonzero(differ).flatten().tolist():
            spring_diff += 1
            # SPRING's own row (no window check) holds the best path into every cell: some start before
            # the window, which is what removes or changes the window DTW's match
            spring_explained += int(bool((rows['spring'][1][b] <= t - X).any()))
    assert n_found > 10  # the comparison saw real matches
    assert spring_diff == spring_explained
    print(f"evaluations {n_eval}, matches {n_found}, SPRING differences {spring_diff} (all starting before the window)")


def _six_recordings(max_length: int):
    """``(Y, tables)``: six paper-like recordings with motions, cut to a common length (at most ``max_length``), and
    the tables of a PPCA database."""
    data, database = paper_like_database("ppca")
    recs = motion_recordings(data)[:6]
    T = min(min(r.values.shape[0] for r in recs), max_length)
    return torch.stack([r.values[:T] for r in recs]).double(), MotionPredictor(database, OnlineConfig(onset_posture="absolute")).tables


def _motion_schedule(B: int, T: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(inside, skipped)`` (B, T) bool: two motions of 40 samples at random times per stream, and 5 % of the
    samples skipped."""
    g = torch.Generator().manual_seed(seed)
    inside = torch.zeros(B, T, dtype=torch.bool)
    for b in range(B):
        for begin in torch.randint(0, T - 40, (2,), generator=g).tolist():
            inside[b, begin : begin + 40] = True
    return inside, torch.rand(B, T, generator=g) < 0.05


def test_few_due_streams_of_a_large_batch_decide_as_the_whole_batch(monkeypatch):
    """With many streams and few of them due (``check``), only those are evaluated: same decisions, starts,
    models and costs as evaluating the whole batch."""
    monkeypatch.setattr(streaming_dtw, "_MANY_CELLS", 0)
    Y, tables = _six_recordings(400)
    B, T = Y.shape[:2]
    cfg = OnlineConfig(**RULE)
    rows = init_rows(tables, cfg, B)
    g = torch.Generator().manual_seed(0)
    min_start = torch.tensor([0, 0, 50, 0, 120, 0])
    n_found = 0
    for t in range(T):
        rows = update_rows(tables, cfg, *rows, Y[:, t], torch.full((B,), t), None, None)
        count = torch.full((B,), t + 1)
        due = torch.rand(B, generator=g) < 0.4
        few = detect_onset(tables, cfg, *rows, count, min_start, due, None)
        every = detect_onset(tables, cfg, *rows, count, min_start, torch.ones(B, dtype=torch.bool), None)
        assert torch.equal(few.detected, every.detected & due)
        hit = few.detected
        assert torch.equal(few.start[hit], every.start[hit]) and torch.equal(few.model[hit], every.model[hit])
        assert torch.equal(few.cost[due], every.cost[due])
        n_found += int(hit.sum())
    assert n_found > 3


def test_reset_rows_forgets_exactly_the_ended_streams(monkeypatch):
    from torchmotion.online.onset import reset_rows

    _, database = paper_like_database("ppca")
    tables = MotionPredictor(database, OnlineConfig(onset_posture="absolute")).tables  # the rows read raw samples
    cfg = OnlineConfig(**RULE)
    g = torch.Generator().manual_seed(0)
    rows, start = init_rows(tables, cfg, 5)
    rows = torch.rand(rows.shape, generator=g, dtype=rows.dtype)
    ended = torch.tensor([False, True, False, False, True])
    for many_cells in (False, True):
        monkeypatch.setattr(streaming_dtw, "_MANY_CELLS", 0 if many_cells else 1 << 30)
        new, new_start = reset_rows(cfg, rows, start, ended)
        assert torch.all(new[ended][..., :-1] == BIG) and torch.equal(new[~ended], rows[~ended])
        # the trailing column (no path): BIG, or that no column is live (read by the large-batch update)
        assert torch.all(new[ended][..., -1] == (NO_LIVE_COLUMN if many_cells else BIG))
        assert new_start is start and not torch.equal(new, rows)
        mine = rows.clone()  # a tensor the caller owns: filled in place, the same values
        filled, _ = reset_rows(cfg, mine, start, ended, owned=True)
        assert torch.equal(filled, new) and (filled is mine) == many_cells


def test_rows_of_streams_inside_a_motion_may_be_forgotten(monkeypatch):
    """Many staggered streams: the rows of the streams ``inside`` a motion come back empty instead of copied; the
    idle streams decide exactly as when every row is carried, through motions that end (``reset_rows``) and
    samples that are skipped."""
    from torchmotion.online.onset import advance_idle_rows, reset_rows

    monkeypatch.setattr(streaming_dtw, "_MANY_CELLS", 0)
    Y, tables = _six_recordings(300)
    B, T = Y.shape[:2]
    cfg = OnlineConfig(**RULE)
    # motions of 40 samples, at random times, per stream (inside: no row update, reset at the end)
    inside_at, skipped = _motion_schedule(B, T, seed=1)
    carried, forgetting = init_rows(tables, cfg, B), init_rows(tables, cfg, B)
    count, min_start = torch.zeros(B, dtype=torch.long), torch.zeros(B, dtype=torch.long)
    n_found = n_forgotten = 0
    for t in range(T):
        inside, valid = inside_at[:, t], ~skipped[:, t]
        idle = valid & ~inside
        carried = advance_idle_rows(tables, cfg, *carried, Y[:, t], count, idle, None, None)[:2]
        forgetting = advance_idle_rows(tables, cfg, *forgetting, Y[:, t], count, idle, None, None, inside)[:2]
        # (their window, the first 1 + LOOKAHEAD columns, empty and no live column; the other cells undefined)
        empty = torch.all(forgetting[0][inside][..., : 1 + LOOKAHEAD] == BIG, -1).all(-1).all(-1)
        n_forgotten += int((empty & torch.all(forgetting[0][inside][..., -1] == NO_LIVE_COLUMN, -1).all(-1)).sum())
        count = count + valid.long()
        check = idle & (torch.remainder(count, cfg.every) == 0)
        a = detect_onset(tables, cfg, *carried, count, min_start, check, None)
        b = detect_onset(tables, cfg, *forgetting, count, min_start, check, None)
        assert torch.equal(a.detected, b.detected)
        hit = a.detected
        assert torch.equal(a.start[hit], b.start[hit]) and torch.equal(a.cost[hit], b.cost[hit])
        assert torch.equal(a.model[hit], b.model[hit])
        n_found += int(hit.sum())
        if t + 1 < T:  # motions that end here: rows reset, later matches start after them
            ended = inside & ~inside_at[:, t + 1]
            if bool(ended.any()):
                carried = reset_rows(cfg, *carried, ended)
                forgetting = reset_rows(cfg, *forgetting, ended)
                min_start = torch.where(ended, count, min_start)
    assert n_found > 3 and n_forgotten > 100


def _poison(rows, start, value, r3):
    """Fill what (R) of ``staggered_live`` leaves undefined, in place: every cell outside its row's window (columns
    from ``min(N + 1, w + LOOKAHEAD)`` on, but the trailing one) with ``value``, and the start of every cell that is
    not below ``r3`` with 200 (no offset of a window of 30 samples); returns how many cells were filled."""
    import torchmotion.functional.staggered_live as live

    N1 = rows.shape[-1]
    width = live._row_widths(rows[..., -1], N1)
    col = torch.arange(N1)
    outside = (col >= (width + live.LOOKAHEAD).clamp(max=N1)[..., None]) & (col < N1 - 1)
    start.masked_fill_(outside | ~(rows < r3), 200)
    rows.masked_fill_(outside, value)
    return int(outside.sum())


@pytest.mark.parametrize("poison", [float("nan"), -1e30, 0.0, "deterministic"])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_large_batch_rows_decide_alike_whatever_their_undefined_cells_hold(dtype, poison, monkeypatch):
    """Many staggered streams: the cells outside each row's window, and the starts of cells not below ``r3``, are
    undefined ((R) of ``staggered_live``): filled with ``poison`` in the new rows and before every read, the
    decisions are those of the generic rows (few-cells path, every cell defined) through motions (their rows
    forgotten, or copied), resets, row restarts and skipped samples. ``deterministic``: torch's deterministic mode,
    which fills uninitialised memory (NaN)."""
    import torchmotion.functional.staggered_live as live
    from torchmotion.online.onset import advance_idle_rows, reset_rows

    data, database = paper_like_database("ppca")
    recs = motion_recordings(data)[:6]
    T = min(min(r.values.shape[0] for r in recs), 300)
    Y = torch.stack([r.values[:T] for r in recs]).to(dtype)
    Y[4, 100:130] += 1e3  # far from every model: no live column, rows left alone (stay), then live again
    tables = MotionPredictor(copy.deepcopy(database).to(dtype), OnlineConfig(onset_posture="absolute")).tables  # (Module.to: in place, the cached one kept)
    B = Y.shape[0]
    cfg = OnlineConfig(**RULE)
    r3 = cfg.r3(tables.n_joints, tables.joint_spread)
    if poison == "deterministic":
        value = float("nan")
        monkeypatch.setattr(torch.utils.deterministic, "fill_uninitialized_memory", True)
        was = torch.are_deterministic_algorithms_enabled()
        torch.use_deterministic_algorithms(True)
    else:
        value = poison
        monkeypatch.setattr(live, "_empty_like",
                            lambda t: torch.full_like(t, value if t.is_floating_point() else 200))

    def many(on: bool):  # the large-batch path (rows with undefined cells) or the few-cells one (full rows)
        monkeypatch.setattr(streaming_dtw, "_MANY_CELLS", 0 if on else 1 << 30)

    inside_at, skipped = _motion_schedule(B, T, seed=3)
    generic, large = init_rows(tables, cfg, B), init_rows(tables, cfg, B)
    count, min_start = torch.zeros(B, dtype=torch.long), torch.zeros(B, dtype=torch.long)
    n_found = n_poisoned = 0
    try:
        for t in range(T):
            inside, valid = inside_at[:, t], ~skipped[:, t]
            idle = valid & ~inside
            many(False)
            generic = advance_idle_rows(tables, cfg, *generic, Y[:, t], count, idle, None, None, inside)[:2]
            many(True)
            n_poisoned += _poison(*large, value, r3)
            # (streams inside a motion: their rows forgotten, or on some samples copied)
            large = advance_idle_rows(tables, cfg, *large, Y[:, t], count, idle, None, None,
                                      inside if t % 3 else None)[:2]
            n_poisoned += _poison(*large, value, r3)
            count = count + valid.long()
            check = idle & (torch.remainder(count, cfg.every) == 0)
            a = detect_onset(tables, cfg, *large, count, min_start, check, None)
            many(False)
            b = detect_onset(tables, cfg, *generic, count, min_start, check, None)
            assert torch.equal(a.detected, b.detected), t
            hit = a.detected
            assert torch.equal(a.start[hit], b.start[hit]) and torch.equal(a.cost[hit], b.cost[hit])
            assert torch.equal(a.model[hit], b.model[hit])
            n_found += int(hit.sum())
            ended = inside & ~inside_at[:, t + 1] if t + 1 < T else torch.zeros_like(inside)
            if bool(ended.any()):  # motions that end here: rows reset, later matches start after them
                generic = reset_rows(cfg, *generic, ended)
                many(True)
                large = reset_rows(cfg, *large, ended)
                min_start = torch.where(ended, count, min_start)
    finally:
        if poison == "deterministic":
            torch.use_deterministic_algorithms(was)
    assert n_found > 3 and n_poisoned > 10**5


def test_defined_rows_let_a_few_streams_of_a_large_batch_go_on_whole(monkeypatch):
    """A few streams taken from a large batch (rows defined on their windows only) go on through the few-cells
    update, which reads whole rows, once ``defined_rows`` has set the undefined cells: decisions equal to the generic
    rows'. Rows that record no live width (few-cells, window rows) come back unchanged."""
    import torchmotion.functional.staggered_live as live
    from torchmotion.online.onset import advance_idle_rows

    monkeypatch.setattr(live, "_empty_like",
                        lambda t: torch.full_like(t, float("nan") if t.is_floating_point() else 200))
    Y, tables = _six_recordings(300)
    B, T = Y.shape[:2]
    cfg = OnlineConfig(**RULE)
    generic, large = init_rows(tables, cfg, B), init_rows(tables, cfg, B)
    never, idle = torch.zeros(B, dtype=torch.long), torch.ones(B, dtype=torch.bool)
    some = torch.tensor([0, 2, 3, 5])
    n_found = 0
    for t in range(T):
        index = torch.full((B,), t)
        if t == 120:  # four streams go on alone: few cells, whole rows read
            large = live.defined_rows(large[0][some]), large[1][some]
            assert torch.all(large[0][..., :-1] <= BIG) and not torch.isnan(large[0]).any()
            generic = generic[0][some], generic[1][some]
            assert torch.equal(live.defined_rows(generic[0]), generic[0])
            B, index, never, idle, Y = len(some), index[some], never[some], idle[some], Y[some]
        monkeypatch.setattr(streaming_dtw, "_MANY_CELLS", 0 if t < 120 else 1 << 30)
        large = advance_idle_rows(tables, cfg, *large, Y[:, t], index, idle, None, None)[:2]
        monkeypatch.setattr(streaming_dtw, "_MANY_CELLS", 1 << 30)
        generic = advance_idle_rows(tables, cfg, *generic, Y[:, t], index, idle, None, None)[:2]
        if (t + 1) % cfg.every:
            continue
        count = index + 1
        monkeypatch.setattr(streaming_dtw, "_MANY_CELLS", 0 if t < 120 else 1 << 30)
        a = detect_onset(tables, cfg, *large, count, never, idle, None)
        monkeypatch.setattr(streaming_dtw, "_MANY_CELLS", 1 << 30)
        b = detect_onset(tables, cfg, *generic, count, never, idle, None)
        assert torch.equal(a.detected, b.detected), t
        hit = a.detected
        assert torch.equal(a.start[hit], b.start[hit]) and torch.equal(a.cost[hit], b.cost[hit])
        n_found += int(hit[: len(some)].sum()) if t >= 120 else 0
    assert n_found > 3
    window_rows = init_rows(tables, OnlineConfig(onset_rows="window"), 2)[0].uniform_(0, 1e3)
    assert torch.equal(live.defined_rows(window_rows), window_rows)
