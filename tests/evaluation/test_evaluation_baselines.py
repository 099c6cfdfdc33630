"""Baselines: open-end DTW against brute-force path enumeration, nearest-neighbour intent, phase bookkeeping."""

import itertools
import math

import pytest
import torch

from torchmotion.evaluation import baselines as B


def _brute_force_cost(q, r):
    """Minimum over every asymmetric path (steps 0, 1 or 2 along r per query sample) starting at (0, 0)."""
    best = math.inf
    for steps in itertools.product((0, 1, 2), repeat=q.shape[0] - 1):
        js = [0]
        for s in steps:
            js.append(js[-1] + s)
        if js[-1] >= r.shape[0]:
            continue
        best = min(best, sum(float(((q[i] - r[j]) ** 2).sum()) for i, j in enumerate(js)))
    return best


def test_open_end_dtw_matches_brute_force():
    g = torch.Generator().manual_seed(3)
    q = torch.randn(5, 2, generator=g, dtype=torch.float64)
    refs = [torch.randn(n, 2, generator=g, dtype=torch.float64) for n in (3, 6, 9)]
    cost = B.open_end_dtw_cost(q, refs)
    expected = torch.tensor([_brute_force_cost(q, r) for r in refs], dtype=torch.float64)
    assert torch.allclose(cost, expected)


def test_open_end_dtw_prefix_of_a_reference_costs_zero():
    r = torch.linspace(0, 1, 20, dtype=torch.float64).reshape(-1, 1)
    assert B.open_end_dtw_cost(r[:7], [r, r + 1])[0] == 0.0


def test_nearest_neighbour_intent_picks_the_closer_class():
    t = torch.linspace(0, 1, 60)
    up = torch.stack([60 * torch.sin(math.pi * t), 10 * t], -1)
    down = torch.stack([20 * torch.sin(math.pi * t), 80 * torch.sin(math.pi * t)], -1)
    demos = [up, up * 1.05, down, down * 0.95]
    labels = ["squat", "squat", "stoop", "stoop"]
    assert B.nearest_neighbour_intent(down[:20] * 1.02, demos, labels) == "stoop"
    assert B.nearest_neighbour_intent(up[:25] * 0.98, demos, labels, downsample=2) == "squat"
    with pytest.raises(ValueError, match="labels"):
        B.nearest_neighbour_intent(up, demos, labels[:2])


def test_hold_last_and_future_phases():
    assert torch.equal(B.hold_last(torch.tensor([1.0, 2.0]), 3), torch.tensor([[1.0, 2.0]] * 3))
    # onset at 10, now at 30, 100 Hz, T_nom 1 s, speed 1 -> phases 0.21 .. 1.00 (80 samples)
    s = B.future_phases(onset=10, current=30, speed=1.0, duration=1.0, rate=100.0)
    assert s.shape == (80,) and s[0] == pytest.approx(0.21) and s[-1] == pytest.approx(1.0)
    # twice as fast: ends at sample 60
    assert B.future_phases(10, 30, 2.0, 1.0, 100.0).shape == (30,)
    assert B.future_phases(10, 30, 0.0, 1.0, 100.0).numel() == 0


def test_conditioning_indices_every_five_percent():
    phases = torch.tensor([0.0, 0.03, 0.05, 0.07, 0.16, 0.19, 0.21, 0.3])
    # 0.05 -> index 2, 0.10 -> index 4 (0.16 passes both 0.10 and 0.15: used once), 0.20 -> index 6
    assert B.conditioning_indices(phases, level=0.2) == [2, 4, 6]
    assert B.conditioning_indices(phases, level=0.05) == [2]
    assert B.conditioning_indices(torch.tensor([0.0, 0.01]), level=0.2) == []


def test_open_end_dtw_agrees_with_functional_dtw():
    from torchmotion.functional.dtw import dtw

    g = torch.Generator().manual_seed(5)
    q = torch.randn(12, 2, generator=g, dtype=torch.float64).cumsum(0)
    refs = torch.randn(3, 30, 2, generator=g, dtype=torch.float64).cumsum(1)
    ours = B.open_end_dtw_cost(q, list(refs))
    theirs = dtw(q.expand(3, -1, -1), refs, step_pattern="asymmetric", open_end=True, along="reference").cost
    assert torch.allclose(ours, theirs)
