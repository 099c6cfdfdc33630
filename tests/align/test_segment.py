"""Segmentation by one reference demonstration: synthetic recordings with known cuts, bad input."""

from __future__ import annotations

import pytest
import torch

from torchmotion.align import Match, segment


def bump(n: int, height: float = 60.0) -> torch.Tensor:
    t = torch.linspace(0, 1, n, dtype=torch.float64)
    shape = torch.sin(torch.pi * t) ** 2
    return torch.stack([height * shape, 0.5 * height * shape ** 2], -1)


def recording(gen, lengths=(80, 60, 110), rests=(40, 55, 35, 50)):
    parts, cuts, pos = [], [], 0
    for k, n in enumerate(lengths):
        parts.append(torch.zeros(rests[k], 2, dtype=torch.float64))
        pos += rests[k]
        parts.append(bump(n, 55 + 10 * k))
        cuts.append((pos, pos + n))
        pos += n
    parts.append(torch.zeros(rests[-1], 2, dtype=torch.float64))
    values = torch.cat(parts) + 0.5 * torch.randn(pos + rests[-1], 2, generator=gen, dtype=torch.float64)
    return values, cuts


def test_finds_every_demonstration_at_its_own_speed():
    gen = torch.Generator().manual_seed(1)
    values, cuts = recording(gen)
    matches = segment(values, bump(80))
    assert len(matches) == 3
    for m, (s, e) in zip(matches, cuts):
        assert isinstance(m, Match) and m.cost >= 0
        assert abs(m.start - s) <= 4 and abs(m.end - e) <= 4, (m, (s, e))


def test_nothing_to_find_is_an_empty_list():
    gen = torch.Generator().manual_seed(2)
    rest = 0.5 * torch.randn(300, 2, generator=gen, dtype=torch.float64)
    assert segment(rest, bump(80)) == []
    assert segment(torch.zeros(300, 2), bump(80).float()) == []  # a constant recording is not an error


def test_filters_are_applied():
    gen = torch.Generator().manual_seed(3)
    values, _ = recording(gen, lengths=(80, 40, 80))  # the middle one is twice as fast as the reference
    found = segment(values, bump(80), min_duration=0.3)
    assert len(found) == 3 and len(found[1]) < 50
    strict = segment(values, bump(80), min_duration=0.75, max_duration=1.2)
    assert strict and all(60 <= len(m) <= 96 for m in strict)
    assert not any(m.start == found[1].start and m.end == found[1].end for m in strict)
    assert segment(values, bump(80), max_cost=1e-3) == []


def test_joint_names_are_matched_by_name():
    from torchmotion.data import Demonstration, Recording

    gen = torch.Generator().manual_seed(4)
    values, cuts = recording(gen)
    rec = Recording(times=torch.arange(values.shape[0], dtype=torch.float64) / 100, values=values.flip(-1),
                    joint_names=("b", "a"), rate=100.0, subject="s", trial="t", segments=[], phase=None)
    ref = bump(80)
    demo = Demonstration(values=ref, times=torch.arange(80, dtype=torch.float64) / 100, label="x", subject="s",
                         trial="t", rate=100.0, joint_names=("a", "b"), phase=None)
    assert [(m.start, m.end) for m in segment(rec, demo)] == [(m.start, m.end) for m in segment(values, ref)]
    bad = Demonstration(values=ref, times=demo.times, label="x", subject="s", trial="t", rate=100.0,
                        joint_names=("a", "c"), phase=None)
    with pytest.raises(ValueError, match="'c'"):
        segment(rec, bad)


@pytest.mark.parametrize(
    "query,reference,match",
    [
        (torch.randn(50, 2), bump(80).float(), "fewer than the reference"),
        (torch.randn(300, 2), torch.ones(80, 2), "constant"),
        (torch.randn(300, 3), bump(80).float(), "joints"),
        (torch.full((300, 2), float("nan")), bump(80).float(), "NaN"),
        (torch.randn(300, 2), torch.cat([bump(80).float(), torch.full((1, 2), float("nan"))]), "NaN"),
        (torch.randn(300), bump(80).float(), "shape"),
    ],
)
def test_bad_input(query, reference, match):
    with pytest.raises(ValueError, match=match):
        segment(query, reference)
