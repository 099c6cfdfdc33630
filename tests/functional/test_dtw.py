"""Hard DTW: dtw-python golden files, brute-force path enumeration, batching, bad input."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.functional._dtw_brute import brute_force
import torchmotion.functional.dtw as dtw_module
from torchmotion.functional.dtw import dtw, dtw_matches, local_minima, warping_path

GOLDEN = Path(__file__).resolve().parents[1] / "assets" / "golden" / "dtw_python.pt"
PATTERNS = ["symmetric2", "symmetric1", "asymmetric"]
BOUNDS = [None, "query", "reference"]


@pytest.fixture(params=["rows", "diagonals"])
def solver(request, monkeypatch):
    """Run a test under each of the two solvers (picked by batch size in normal use)."""
    monkeypatch.setattr(dtw_module, "_DIAGONAL_MIN_BATCH", 1 if request.param == "diagonals" else 10**9)
    return request.param


@pytest.mark.parametrize("case", range(24))
def test_matches_dtw_python(case, solver):
    rec = torch.load(GOLDEN)[case]
    q, r = rec["query"], rec["reference"]
    res = dtw(q, r, rec["pattern"], open_begin=rec["open_begin"], open_end=rec["open_end"], along="reference")
    # dtw-python's .distance is the unnormalised accumulated cost
    torch.testing.assert_close(res.cost, torch.tensor(rec["distance"], dtype=torch.float64), rtol=1e-10, atol=1e-10)
    gold = rec["cost_matrix"]
    finite = torch.isfinite(gold)
    torch.testing.assert_close(res.accumulated[finite], gold[finite], rtol=1e-10, atol=1e-10)
    assert torch.isinf(res.accumulated[~finite]).all()
    path = warping_path(q, r, res)
    torch.testing.assert_close(path[:, 0], rec["index1"])
    torch.testing.assert_close(path[:, 1], rec["index2"])


@pytest.mark.parametrize("pattern,begin,end", list(itertools.product(PATTERNS, BOUNDS, BOUNDS)))
def test_brute_force_all_boundaries(pattern, begin, end, solver):
    gen = np.random.default_rng(hash((pattern, begin, end)) % 2**32)
    for tq, tr in [(4, 3), (3, 5), (5, 5), (1, 4), (4, 1)]:
        q, r = gen.normal(size=(tq, 2)), gen.normal(size=(tr, 2))
        along = (begin or "query", end or "query")
        res = dtw(torch.from_numpy(q), torch.from_numpy(r), pattern, begin is not None, end is not None, along)
        best = brute_force(q, r, pattern, begin, end)
        want = torch.tensor([b[0] for b in best], dtype=torch.float64)
        torch.testing.assert_close(res.end_costs, want, rtol=1e-12, atol=1e-12)
        for k, (cost, s0, path) in enumerate(best):
            if np.isfinite(cost):
                assert int(res.end_starts[k]) == s0
        k = int(res.end)
        if np.isfinite(best[k][0]):
            got = warping_path(torch.from_numpy(q), torch.from_numpy(r), res)
            assert [tuple(p) for p in got.tolist()] == best[k][2]
            assert int(res.start) == best[k][1]


def test_batched_equals_stack_of_items(solver):
    q = torch.randn(2, 3, 7, 2, dtype=torch.float64)
    r = torch.randn(3, 11, 2, dtype=torch.float64)  # broadcasts over the leading 2
    for pattern in PATTERNS:
        for along in ["query", "reference", ("query", "reference")]:
            res = dtw(q, r, pattern, True, True, along)
            assert res.cost.shape == (2, 3) and res.accumulated.shape == (2, 3, 7, 11)
            for a in range(2):
                for b in range(3):
                    one = dtw(q[a, b], r[b], pattern, True, True, along)
                    torch.testing.assert_close(res.accumulated[a, b], one.accumulated)
                    assert torch.equal(res.end_starts[a, b], one.end_starts)


def test_solvers_agree_without_accumulated():
    q = torch.randn(40, 9, 3, dtype=torch.float64)
    r = torch.randn(40, 17, 3, dtype=torch.float64)
    for pattern in PATTERNS:
        for along in ["query", "reference", ("query", "reference")]:
            full = dtw(q, r, pattern, True, True, along)  # diagonal solver (batch 40)
            lean = dtw(q, r, pattern, True, True, along, return_accumulated=False)
            assert lean.accumulated is None
            torch.testing.assert_close(lean.end_costs, full.end_costs)
            rows = [dtw(q[b], r[b], pattern, True, True, along) for b in range(40)]  # row solver
            torch.testing.assert_close(full.end_costs, torch.stack([x.end_costs for x in rows]))
            assert torch.equal(full.end_starts, torch.stack([x.end_starts for x in rows]))


def test_long_batch_chunks_agree(solver):
    # more batch members than one cache chunk holds
    q = torch.randn(700, 6, 2, dtype=torch.float64)
    r = torch.randn(700, 80, 2, dtype=torch.float64)
    res = dtw(q, r, "symmetric2", True, True, "reference")
    for b in [0, 409, 699]:
        one = dtw(q[b], r[b], "symmetric2", True, True, "reference")
        torch.testing.assert_close(res.cost[b], one.cost)
        assert int(res.start[b]) == int(one.start)


def test_float32_close_to_float64():
    q, r = torch.randn(40, 3) * 20, torch.randn(25, 3) * 20
    for pattern in PATTERNS:
        r32 = dtw(q, r, pattern, True, True, "query")
        r64 = dtw(q.double(), r.double(), pattern, True, True, "query")
        assert r32.cost.dtype == torch.float32
        torch.testing.assert_close(r32.cost.double(), r64.cost, rtol=1e-5, atol=1e-3)


def test_segment_like_matches_find_embedded_copies():
    t = torch.linspace(0, 1, 20, dtype=torch.float64)
    ref = torch.stack([torch.sin(torch.pi * t), t * (1 - t)], -1) * 10
    rest = torch.zeros(15, 2, dtype=torch.float64)
    slow = ref.repeat_interleave(2, dim=0)  # half speed: vertical steps cost nothing extra
    query = torch.cat([rest, ref, rest, slow, rest])
    m = dtw_matches(query, ref, along="query").as_list()
    good = [x for x in m if x[2] < 1e-9]
    assert [(s, e) for s, e, _ in good[:1]] == [(15, 34)]
    # each sample of the slow copy is doubled, so its first and last pair tie: any of them is exact
    assert len(good) == 2 and good[1][0] in (50, 51) and good[1][1] in (88, 89)


def test_local_minima():
    v = torch.tensor([3.0, 1.0, 2.0, 2.0, 0.5, 0.5, 4.0, float("inf"), 1.0])
    assert local_minima(v).tolist() == [False, True, False, False, True, False, False, False, True]
    assert local_minima(torch.tensor([2.0])).tolist() == [True]


@pytest.mark.parametrize(
    "q,r,match",
    [
        (torch.randn(5, 2), torch.randn(6, 3), "same number of joints"),
        (torch.randn(5), torch.randn(6, 1), "shape"),
        (torch.full((5, 1), float("nan")), torch.randn(6, 1), "NaN"),
        (torch.randn(5, 1).int(), torch.randn(6, 1), "floating"),
        (torch.randn(2, 5, 1), torch.randn(3, 6, 1), "broadcast"),
        (torch.randn(0, 1), torch.randn(6, 1), "at least one"),
    ],
)
def test_bad_input(q, r, match):
    with pytest.raises(ValueError, match=match):
        dtw(q, r)


def test_bad_options():
    q, r = torch.randn(5, 1), torch.randn(6, 1)
    with pytest.raises(ValueError, match="step_pattern"):
        dtw(q, r, "symmetric5")
    with pytest.raises(ValueError, match="along"):
        dtw(q, r, open_begin=True, along="time")
