"""Segmentation and alignment on the paper-like dataset and on the real opencap-expert1 squats."""

from __future__ import annotations

import pytest
import torch

from torchmotion.align import align_demos, segment

JOINTS = ["hip_flexion_r", "knee_angle_r", "arm_flex_r"]
#: hand-picked first repetition of squats1.mot (hip flexion leaves / returns to standing, about 5 deg)
SQUATS1_REFERENCE = slice(30, 232)


@pytest.fixture(scope="module")
def paper_like():
    from torchmotion.datasets import paper_like

    return paper_like()


def _iou(a, b):
    inter = max(0, min(a[1], b[1]) - max(a[0], b[0]))
    return inter / (max(a[1], b[1]) - min(a[0], b[0]))


@pytest.mark.parametrize("label", ["squat", "stoop"])
def test_segmentation_finds_every_paper_like_demonstration(paper_like, label):
    """Each demonstration is found with the other demonstration of its trial as the reference (as the real squats
    are with a repetition of their own recording, below). A reference from another subject or trial is not
    enough on paper_like: its posture offset (arm 9 deg within a subject, 17 across, as the real subject's arm
    at the onset spreads 17.7 deg over its repetitions) puts 6-33 % of the matches over ``max_cost``; see the next
    test."""
    recs = [r for r in paper_like.recordings if r.segments and r.segments[0].label == label]
    start_err, end_err, extra, n_true, overlaps = [], [], 0, 0, []
    for rec in recs:
        for k, seg in enumerate(rec.segments):
            matches = segment(rec, rec.demonstration(1 - k))
            n_true += 1
            ious = [(_iou((m.start, m.end), (seg.start, seg.end)), j) for j, m in enumerate(matches)]
            best, j = max(ious) if ious else (0.0, None)
            # found = the best match overlaps it by 40 % (intersection over union); see below for how well
            assert best >= 0.4, f"{rec.subject}/{rec.trial}: demonstration {seg} not found in {matches}"
            overlaps.append(best)
            start_err.append(matches[j].start - seg.start)
            end_err.append(matches[j].end - seg.end)
            extra += max(0, len(matches) - len(rec.segments))
    s, e = torch.tensor(start_err, dtype=torch.float64), torch.tensor(end_err, dtype=torch.float64)
    print(f"\n{label}: {n_true} demonstrations in {len(recs)} recordings, {extra} extra matches; start error mean "
          f"{s.mean():+.1f} |mean| {s.abs().mean():.1f} worst {s.abs().max():.0f}; end error mean {e.mean():+.1f} "
          f"|mean| {e.abs().mean():.1f} worst {e.abs().max():.0f} samples (100 Hz); overlap (IoU) mean "
          f"{sum(overlaps) / len(overlaps):.3f} worst {min(overlaps):.3f}")
    assert extra == 0
    # A reference cut from a put-down ends in another posture than a pick-up (box held): then a match
    # can run on into the following rest. Seed 0: 0 (squat) and 2 (stoop) of 94.
    assert sum(o < 0.7 for o in overlaps) <= 3
    # Seed 0: start |mean| 12.7 / 9.2, end 21.4 / 24.0 samples (squat / stoop), 95 % 39 / 24 and 43 / 53. The
    # end is the fuzzier: the labelled end is where the fall stops with 5 +- 2 % of the amplitude left, which
    # then settles with a time constant of 0.05-0.4 s, so a match may end anywhere in that settling.
    assert s.abs().mean() < 25 and e.abs().mean() < 30
    assert s.abs().quantile(0.95) < 45 and e.abs().quantile(0.95) < 60


@pytest.mark.parametrize("label, share", [("squat", 0.8), ("stoop", 0.6)])
def test_segmentation_with_another_subjects_reference(paper_like, label, share):
    """One reference (S1's first demonstration) on every subject's recordings: what it finds is a demonstration
    (no extra match), but it finds only most of them: seed 0 83/94 squats, 63/94 stoops (the stoop's smaller
    amplitude makes ``max_cost``, a quarter of its own excursion's cost, tighter against the same offsets)."""
    recs = [r for r in paper_like.recordings if r.segments and r.segments[0].label == label]
    reference = recs[0].demonstration(0)
    found = n_true = extra = 0
    for rec in recs:
        matches = segment(rec, reference)
        hit = set()
        for seg in rec.segments:
            n_true += 1
            ious = [(_iou((m.start, m.end), (seg.start, seg.end)), j) for j, m in enumerate(matches)]
            best, j = max(ious) if ious else (0.0, None)
            if best >= 0.4:
                found += 1
                hit.add(j)
        extra += len(matches) - len(hit)
    print(f"\n{label}: {found}/{n_true} found with {recs[0].subject}'s reference, {extra} extra")
    assert extra <= 1 and found > share * n_true


def _squats(shared_data, trial):
    from torchmotion.data import read_mot

    return read_mot(shared_data / "opencap-expert1" / f"{trial}.mot").select(JOINTS)


def _threshold_reps(hip: torch.Tensor, level: float = 15.0, min_len: int = 20):
    """Repetitions as the runs (of at least ``min_len`` samples) where hip flexion exceeds ``level`` degrees."""
    above = (hip > level).int()
    edges = above.diff()
    starts = (torch.nonzero(edges == 1).flatten() + 1).tolist()
    ends = (torch.nonzero(edges == -1).flatten() + 1).tolist()
    return [(s, e) for s, e in zip(starts, ends) if e - s >= min_len]


def test_segmentation_finds_the_five_real_squats(shared_data):
    rec = _squats(shared_data, "squats1")
    reference = rec.values[SQUATS1_REFERENCE]
    matches = segment(rec, reference)
    reps = _threshold_reps(rec.values[:, 0])
    print(f"\nsquats1: matches {[(m.start, m.end, round(m.cost)) for m in matches]}; hip > 15 deg runs {reps}")
    assert len(reps) == 5 and len(matches) == 5
    # one match per repetition, overlapping its threshold run by at least 70 % (intersection over union)
    for m, (s, e) in zip(matches, reps):
        assert _iou((m.start, m.end), (s, e)) >= 0.7, (m, (s, e))


@pytest.fixture(scope="module")
def real_reps():
    from tests.conftest import SHARED_DATA

    if not SHARED_DATA.is_dir():
        pytest.skip(f"real recordings not found at {SHARED_DATA}")
    demos = []
    for trial in ["squats1", "squatsAsym1"]:
        rec = _squats(SHARED_DATA, trial)
        ref = _squats(SHARED_DATA, "squats1").values[SQUATS1_REFERENCE]
        demos += [rec.values[m.start : m.end] for m in segment(rec, ref)]
    return demos


@pytest.mark.parametrize("method", ["ltw_nlaaf", "dba"])
def test_alignment_lowers_variance_on_real_squats(real_reps, method):
    assert len(real_reps) == 10
    lin = align_demos(real_reps, 100.0, "linear", 100).values.var(0).mean()
    out = align_demos(real_reps, 100.0, method, 100)
    var = out.values.var(0).mean()
    print(f"\nreal squats (10 reps): across-demo variance linear {lin:.1f}, {method} {var:.1f} deg^2")
    assert torch.all(out.warps.diff(dim=-1) > 0)
    assert var < 0.8 * lin


@pytest.mark.parametrize("method", ["ltw_nlaaf", "dba"])
def test_alignment_lowers_variance_on_paper_like(paper_like, method):
    demos = paper_like.demonstrations(label="stoop")[:16]
    lin = align_demos(demos, 100.0, "linear", 100).values.var(0).mean()
    out = align_demos(demos, 100.0, method, 100)
    var = out.values.var(0).mean()
    # the ideal: every demo read at its true phase (the generator's), on the same grid
    grid = torch.linspace(0, 1, 100, dtype=torch.float64)
    ideal = torch.stack([
        torch.stack([torch.from_numpy(__import__("numpy").interp(grid.numpy(), d.phase.double().numpy(),
                                                                  d.values[:, j].double().numpy()))
                     for j in range(d.values.shape[1])], -1) for d in demos
    ]).var(0).mean()
    print(f"\npaper-like stoop (16 demos): across-demo variance linear {lin:.1f}, {method} {var:.1f}, "
          f"true phase {ideal:.1f} deg^2")
    assert torch.all(out.warps.diff(dim=-1) > 0)
    assert var < 0.8 * lin
