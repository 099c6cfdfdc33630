"""The embedded synthetic default: counts, ground-truth consistency, variation, determinism."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchmotion.data import DataFormatError
from torchmotion.datasets import PHASE_SPEED_VARIANCE, paper_like


@pytest.fixture(scope="module")
def data():
    return paper_like(seed=0)


def test_counts(data):
    assert data.counts() == {"lift_knee": 44, "lift_shoulder": 43, "squat": 94, "stoop": 94}
    assert data.subjects == [f"S{i}" for i in range(1, 9)]
    assert data.rate == 100.0 and data.joint_names == ("arm_flex_r", "hip_flexion_r")
    for label in ("squat", "stoop"):
        trials = [r for r in data.recordings if r.segments[0].label == label]
        assert len(trials) == 47 and all(len(r.segments) == 2 for r in trials)
    lifts = [r for r in data.recordings if r.segments[0].label.startswith("lift")]
    assert len(lifts) == 87 and all(len(r.segments) == 1 for r in lifts)
    for fold in data.leave_one_subject_out():
        assert sum(fold.train.counts().values()) + sum(fold.test.counts().values()) == 275


def test_segments_inside_with_rests(data):
    for r in data.recordings:
        T = len(r)
        if r.segments[0].label.startswith("lift"):  # already segmented: the recording is the demonstration
            assert (r.segments[0].start, r.segments[0].end) == (0, T)
            continue
        first, second = r.segments
        assert first.start >= 100 and T - second.end >= 100  # >= 1 s of rest before and after
        assert second.start - first.end >= 30  # rest between the two demonstrations (0.3-3.0 s, as short as real)
        # no motion during rests: only sway, sensor noise and, in its first 0.5 s, the settling of the last motion
        rests = [r.values[: first.start], r.values[first.end + 50 : second.start], r.values[second.end + 50 :]]
        for rest in rests:
            if len(rest):  # two sway components of 1.2 deg each: at most 4.8 deg from any mean, plus noise
                assert float((rest - rest.mean(0)).abs().max()) < 5.3
        for s in r.segments:
            assert float(np.ptp(r.values[s.start : s.end, 1].numpy())) > 50.0  # hip flexion moves a lot
    gaps = [r.segments[1].start - r.segments[0].end for r in data.recordings if len(r.segments) == 2]
    assert max(gaps) - min(gaps) > 150  # rests of varying length


def test_phase_ground_truth(data):
    for r in data.recordings:
        inside = torch.zeros(len(r), dtype=torch.bool)
        for s in r.segments:
            inside[s.start : s.end] = True
            p = r.phase[s.start : s.end]
            assert float(p[0]) == 0.0 and float(p[-1]) == pytest.approx(1.0, abs=1e-12)
            assert bool((torch.diff(p) > 0).all()) and float(p.min()) >= 0.0 and float(p.max()) <= 1.0
        assert bool(torch.isnan(r.phase[~inside]).all())


def test_speed_variance_and_durations(data):
    demos = data.demonstrations(label="squat") + data.demonstrations(label="stoop")
    speeds = np.array([d.speed for d in demos])
    assert np.var(speeds, ddof=1) == pytest.approx(PHASE_SPEED_VARIANCE, rel=0.02)
    for d in demos + data.demonstrations(label="lift_knee"):
        assert d.speed * d.duration == pytest.approx(data.meta["nominal_durations"][d.label], rel=1e-9)
    per_subject = [np.mean([d.speed for d in demos if d.subject == s]) for s in data.subjects]
    assert np.std(per_subject) > 0.02  # subject-level speed differences, not only trial-level


def test_box_already_held(data):
    trials = [r for r in data.recordings if r.segments[0].label in ("squat", "stoop")]
    held = [r for r in trials if r.meta["box_held_at_start"]]
    assert len(held) == 16  # one per subject and motion
    for r in trials:
        tags = [s.tag for s in r.segments]
        assert tags == (["put_down", "pick_up"] if r.meta["box_held_at_start"] else ["pick_up", "put_down"])
    arm_start = lambda rs: np.mean([float(r.values[:50, 0].mean()) for r in rs])  # noqa: E731
    assert arm_start(held) - arm_start([r for r in trials if r not in held]) > 10.0  # box in hands: arm raised


def _mean_at_phase(demos, phase):
    return np.mean([[np.interp(phase, d.phase.numpy(), d.values[:, j].numpy()) for j in range(2)] for d in demos], 0)


def test_squat_and_stoop_alike_early_apart_later(data):
    squat, stoop = data.demonstrations(label="squat"), data.demonstrations(label="stoop")
    early = np.abs(_mean_at_phase(squat, 0.1) - _mean_at_phase(stoop, 0.1))
    later = np.abs(_mean_at_phase(squat, 0.45) - _mean_at_phase(stoop, 0.45))
    assert (early < 4.0).all(), early
    assert later[0] > 25.0 and later[1] > 8.0, later
    spread = np.std([d.values[:, 1].max() for d in squat])
    assert spread > 5.0  # subject and trial amplitude variation


def test_deterministic_and_seeded(data):
    again = paper_like(seed=0)
    assert all(torch.equal(a.values, b.values) and a.segments == b.segments for a, b in zip(data.recordings, again.recordings))
    other = paper_like(seed=1)
    assert not torch.equal(other.recordings[0].values[:100], data.recordings[0].values[:100])
    assert other.counts() == data.counts()


def test_joint_choice():
    three = paper_like(seed=0, joints=("hip_flexion_r", "knee_angle_r", "arm_flex_r"))
    assert three.joint_names == ("hip_flexion_r", "knee_angle_r", "arm_flex_r")
    squat_knee = np.mean([d.values[:, 1].max() for d in three.demonstrations(label="squat")])
    stoop_knee = np.mean([d.values[:, 1].max() for d in three.demonstrations(label="stoop")])
    assert squat_knee > stoop_knee + 50
    with pytest.raises(DataFormatError, match="unknown joints.*available: arm_flex_r"):
        paper_like(joints=("elbow_flex_r",))
