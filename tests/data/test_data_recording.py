"""Recording / Segment / Demonstration containers and resampling (checked against numpy.interp)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchmotion.data import DataFormatError, Recording, Segment


def make_recording(T=201, rate=100.0, with_phase=True):
    times = torch.arange(T, dtype=torch.float64) / rate
    values = torch.stack([torch.sin(times), times**2], dim=1).float()
    segments = [Segment(20, 80, "squat", tag="pick_up", speed=1.05), Segment(120, 181, "stoop")]
    phase = None
    if with_phase:
        phase = torch.full((T,), float("nan"), dtype=torch.float64)
        for s in segments:
            phase[s.start : s.end] = torch.linspace(0, 1, len(s), dtype=torch.float64)
    return Recording(times, values, ("arm_flex_r", "hip_flexion_r"), rate, "s1", "t1", segments, phase, "mem")


def test_demonstration_cut_out():
    rec = make_recording()
    demo = rec.demonstration(0)
    assert demo.values.shape == (60, 2)
    assert float(demo.times[0]) == 0.0
    assert math.isclose(demo.duration, 59 / 100.0)
    assert torch.equal(demo.values, rec.values[20:80])
    assert demo.label == "squat" and demo.tag == "pick_up" and demo.speed == 1.05
    assert demo.phase[0] == 0 and demo.phase[-1] == 1
    assert [d.label for d in rec.demonstrations()] == ["squat", "stoop"]
    with pytest.raises(IndexError):
        rec.demonstration(2)


def test_select_orders_and_errors_list_columns():
    rec = make_recording()
    sel = rec.select(["hip_flexion_r", "arm_flex_r"])
    assert sel.joint_names == ("hip_flexion_r", "arm_flex_r")
    assert torch.equal(sel.values[:, 0], rec.values[:, 1])
    assert rec.select("arm_flex_r").values.shape == (201, 1)
    with pytest.raises(DataFormatError, match=r"knee_angle_r.*columns present: arm_flex_r, hip_flexion_r"):
        rec.select(["knee_angle_r"])


@pytest.mark.parametrize("new_rate", [120.0, 60.0, 37.0])
def test_resample_matches_numpy_interp(new_rate):
    rec = make_recording()
    out = rec.resample(new_rate)
    t_new = np.arange(0, 2.0 + 1e-9, 1 / new_rate)
    assert out.rate == new_rate and out.values.shape == (len(t_new), 2)
    np.testing.assert_allclose(out.times.numpy(), t_new, atol=1e-12)
    for d in range(2):
        expected = np.interp(t_new, rec.times.numpy(), rec.values[:, d].double().numpy())
        np.testing.assert_allclose(out.values[:, d].numpy(), expected, rtol=1e-6, atol=1e-6)
    assert out.values.dtype == rec.values.dtype


def test_resample_maps_segments_by_time_and_phase():
    rec = make_recording()
    out = rec.resample(120.0)
    for old, new in zip(rec.segments, out.segments):
        t0, t1 = float(rec.times[old.start]), float(rec.times[old.end - 1])
        inside = out.times[new.start : new.end]
        assert float(inside[0]) >= t0 - 1e-9 and float(inside[-1]) <= t1 + 1e-9
        # maximal: the neighbours lie outside the old span
        assert float(out.times[new.start - 1]) < t0 and float(out.times[new.end]) > t1
        assert new.label == old.label and new.tag == old.tag and new.speed == old.speed
    phase = out.phase
    inside = torch.zeros_like(phase, dtype=torch.bool)
    for s in out.segments:
        inside[s.start : s.end] = True
        p = phase[s.start : s.end]
        assert bool((torch.diff(p) > 0).all()) and float(p.min()) >= 0 and float(p.max()) <= 1
        expected = np.interp(out.times[s.start : s.end].numpy(), rec.times.numpy(), np.nan_to_num(rec.phase.numpy()))
        np.testing.assert_allclose(p.numpy(), expected, atol=1e-12)
    assert bool(torch.isnan(phase[~inside]).all())


def test_resample_same_rate_is_identity():
    rec = make_recording()
    out = rec.resample(100.0)
    assert torch.allclose(out.values, rec.values) and out.segments == rec.segments
    torch.testing.assert_close(out.phase, rec.phase, equal_nan=True)


def test_validation_errors_name_the_source():
    times = torch.tensor([0.0, 0.01, 0.01, 0.03], dtype=torch.float64)
    with pytest.raises(DataFormatError, match=r"mem.*increase strictly; sample 2"):
        Recording(times, torch.zeros(4, 1), ("a",), 100.0, source="mem")
    times = torch.arange(4, dtype=torch.float64) / 100
    with pytest.raises(DataFormatError, match="2 joint names"):
        Recording(times, torch.zeros(4, 1), ("a", "b"), 100.0)
    values = torch.zeros(4, 1)
    values[2, 0] = float("nan")
    with pytest.raises(DataFormatError, match="non-finite value at sample 2"):
        Recording(times, values, ("a",), 100.0, source="mem")
    with pytest.raises(DataFormatError, match="ends past the 4 samples"):
        Recording(times, torch.zeros(4, 1), ("a",), 100.0, segments=[Segment(1, 5, "x")])
    with pytest.raises(ValueError, match="start < end"):
        Segment(3, 3, "x")


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(
    steps=st.lists(st.floats(0.001, 0.05), min_size=2, max_size=60),
    new_rate=st.floats(5.0, 400.0),
    seed=st.integers(0, 2**16),
)
def test_resample_property_irregular_times(steps, new_rate, seed):
    times = torch.tensor(np.concatenate([[0.0], np.cumsum(steps)]), dtype=torch.float64)
    values = torch.from_numpy(np.random.default_rng(seed).normal(size=(len(times), 2)))
    T = len(times)
    rec = Recording(times, values, ("a", "b"), 100.0, segments=[Segment(0, T, "x"), Segment(T // 2, T, "y")])
    out = rec.resample(new_rate)
    assert float(out.times[-1]) <= float(times[-1]) + 1e-9 and float(out.times[-1]) > float(times[-1]) - 1 / new_rate
    for d in range(2):
        np.testing.assert_allclose(out.values[:, d].numpy(), np.interp(out.times.numpy(), times.numpy(), values[:, d].numpy()), atol=1e-9)
    assert (out.segments[0].start, out.segments[0].end) == (0, len(out))
    for old, new in zip(rec.segments, out.segments):
        assert 0 <= new.start < new.end <= len(out)
        span = out.times[new.start : new.end]
        t0, t1 = float(times[old.start]), float(times[old.end - 1])
        if t1 - t0 >= 1 / new_rate:  # long enough to hold a new sample: it holds exactly those in its span
            assert float(span[0]) >= t0 - 1e-9 and float(span[-1]) <= t1 + 1e-9
