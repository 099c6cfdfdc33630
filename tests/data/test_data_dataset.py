"""MotionDataset grouping, filtering and leave-one-subject-out folds."""

from __future__ import annotations

import pytest
import torch

from torchmotion.data import DataFormatError, MotionDataset, Recording, Segment


def rec(subject, trial, labels, rate=100.0, names=("a", "b")):
    T = 50 * len(labels) + 10
    segments = [Segment(5 + 50 * k, 45 + 50 * k, label) for k, label in enumerate(labels)]
    times = torch.arange(T, dtype=torch.float64) / rate
    return Recording(times, torch.randn(T, len(names)), names, rate, subject, trial, segments)


@pytest.fixture
def data():
    return MotionDataset(
        "toy",
        [rec("s1", "t1", ["squat", "squat"]), rec("s2", "t1", ["stoop"]), rec("s1", "t2", ["stoop"]), rec("s3", "t1", ["squat"])],
    )


def test_grouping(data):
    assert data.subjects == ["s1", "s2", "s3"]
    assert data.labels == ["squat", "stoop"]
    assert data.counts() == {"squat": 3, "stoop": 2}
    assert len(data.demonstrations(label="squat", subject="s1")) == 2
    assert {d.subject for d in data.demonstrations(exclude_subject="s1")} == {"s2", "s3"}
    groups = data.by_label(subjects=["s2", "s3"])
    assert {k: len(v) for k, v in groups.items()} == {"squat": 1, "stoop": 1}
    assert len(data.recordings_of("s1")) == 2
    assert data.rate == 100.0 and data.joint_names == ("a", "b")


def test_leave_one_subject_out(data):
    folds = list(data.leave_one_subject_out())
    assert [f.held_out for f in folds] == ["s1", "s2", "s3"]
    for fold in folds:
        assert fold.held_out not in fold.train.subjects
        assert fold.test.subjects == [fold.held_out]
        assert len(fold.train) + len(fold.test) == len(data)


def test_mixed_rates_or_joints_rejected():
    with pytest.raises(DataFormatError, match="resample first"):
        MotionDataset("x", [rec("s1", "t1", ["a"]), rec("s2", "t1", ["a"], rate=120.0)])
    with pytest.raises(DataFormatError, match="select common joints"):
        MotionDataset("x", [rec("s1", "t1", ["a"]), rec("s2", "t1", ["a"], names=("a", "c"))])


def test_select_and_resample(data):
    assert data.select("b").joint_names == ("b",)
    assert data.resample(50.0).rate == 50.0
