"""paper_like against the real OpenCap squats: the realism statistics (tested on constructed signals first), the
generator's figures against stored target ranges, and against the real files where ../shared/data is present."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torchmotion.datasets import opencap_expert1, paper_like
from torchmotion.datasets import realism as R

RATE = 100.0
# The real subject (squats1 + squatsAsym1, 10 repetitions), as measured by torchmotion.datasets.realism; the
# generator's targets are derived from these (issue 14).
REAL = {"within": (18.7, 7.9), "arm_peak": (125.6, 15.7), "white_noise": (0.05, 0.075), "sway": 0.85,
        "rests": (0.25, 0.63), "abruptness": 0.28, "duration_cv": 0.062}


# ---------------------------------------------------------------- the statistics on signals with a known answer

def test_white_noise_of_white_noise_on_a_slow_signal():
    rng = np.random.default_rng(0)
    t = np.arange(20000) / RATE
    slow = 30 * np.sin(2 * np.pi * 0.2 * t)  # second difference ~1e-4 deg: far below the noise
    x = np.stack([slow + rng.normal(0, 0.1, t.size), rng.normal(0, 0.5, t.size)], 1)
    np.testing.assert_allclose(R.white_noise_std(x), [0.1, 0.5], rtol=0.04)


def test_spread_of_offset_copies_is_the_std_of_the_offsets():
    offsets = np.array([-3.0, 0.0, 1.0, 6.0])
    reps = []
    for length, c in zip((101, 151, 201, 121), offsets):  # a triangle: linear resampling is exact on it
        tri = 100 * (1 - np.abs(np.linspace(-1, 1, length)))
        reps.append(np.stack([tri + c, 0.5 * tri - c], 1))
    spread = R.repetition_spread(R.time_normalise(reps))  # different lengths, same shape: only the offsets differ
    np.testing.assert_allclose(spread, [offsets.std(), offsets.std()], rtol=1e-12)


def _constructed_recording():
    """Rest 5 deg, two repetitions (an abrupt linear start at 60 deg/s for 0.3 s, then a smooth excursion)."""
    rest = np.full(100, 5.0)
    ramp = 5.0 + 0.6 * np.arange(1, 31)  # 60 deg/s from the first sample on
    up_down = 23.0 + 80 * np.sin(np.linspace(0, np.pi, 151))[1:-1]
    fall = np.linspace(23.0, 5.0, 31)[:-1]
    rep = np.concatenate([ramp, up_down, fall])
    hip = np.concatenate([rest, rep, rest[:40], rep, rest])
    spans = [(100, 100 + len(rep)), (140 + len(rep), 140 + 2 * len(rep))]
    return hip, spans


def test_find_repetitions_and_rests_on_a_constructed_recording():
    hip, spans = _constructed_recording()
    found = R.find_repetitions(hip, RATE)
    assert len(found) == 2
    for (s, e), (s0, e0) in zip(found, spans):
        assert abs(s - s0) <= 1 and abs(e - e0) <= 1  # visible from the first moving sample to the last
    assert [(e - s) for s, e in R.rests_between(found)] == pytest.approx([40], abs=2)
    assert R.find_repetitions(hip[:140], RATE) == []  # cut after 0.4 s of motion: too short to count


def test_onset_abruptness_of_a_ramp_start():
    hip, spans = _constructed_recording()
    speed = np.gradient(hip) * RATE
    s, e = spans[0]
    expected = speed[s:s + 5].mean() / speed[s:e].std()
    assert R.onset_abruptness(hip, spans[0], RATE) == pytest.approx(expected, rel=1e-12)
    assert R.onset_abruptness(hip, spans[0], RATE) == pytest.approx(60 / speed[s:e].std(), rel=1e-12)  # 60 deg/s
    cosine = 5 + 50 * (1 - np.cos(np.linspace(0, 2 * np.pi, 201)))  # zero slope at the start
    assert R.onset_abruptness(cosine, (0, 201), RATE) < 0.1


def test_sway_of_a_linear_drift_and_duration_cv():
    drift = np.arange(300) * 0.04  # 4 deg/s: a 25-sample window holds a ramp of std 0.04 * sqrt((25^2 - 1) / 12)
    sway = R.sway_std(drift[:, None], [(0, 100), (150, 170)], RATE)  # the 20-sample rest holds no whole window
    assert sway == pytest.approx([0.04 * math.sqrt((25**2 - 1) / 12)], rel=1e-12)
    assert np.isnan(R.sway_std(drift[:, None], [(0, 20)], RATE)).all()
    assert R.duration_cv([1.0, 2.0, 3.0]) == pytest.approx(np.std([1, 2, 3]) / 2)


def test_bad_statistic_input():
    with pytest.raises(ValueError, match="repetition_spread.*R >= 2"):
        R.repetition_spread(np.zeros((1, 10, 2)))
    with pytest.raises(ValueError, match="find_repetitions: hip must be 1-D"):
        R.find_repetitions(np.zeros((10, 2)), RATE)


# ---------------------------------------------------------------- paper_like against stored targets

def _trials(data, label, spans="labelled"):
    out = []
    for r in data.recordings:
        if r.segments[0].label != label:
            continue
        v = r.values.double().numpy()[:, :2]
        found = [(s.start, s.end) for s in r.segments] if spans == "labelled" else R.find_repetitions(v[:, 1], RATE)
        out.append((v, found, r.subject))
    return out


@pytest.fixture(scope="module")
def squats():
    data = paper_like(seed=0)
    return data, R.summarise(_trials(data, "squat"), RATE)


def test_paper_like_within_and_across_subject_spread(squats):
    _, t = squats
    low, high = np.array(REAL["within"]) * 0.8, np.array(REAL["within"]) * 1.2  # the real subject's +-20 %
    assert ((t["within"] > low) & (t["within"] < high)).all(), t["within"]
    ratio = t["across"] / t["within"]
    assert ((ratio > 1.5) & (ratio < 2.0)).all(), ratio  # subjects differ more than one subject's repetitions


def test_across_subject_spread_is_the_design_for_every_seed():
    """The cohort's terms are balanced (synthetic._cohort), so the ratio is the design's, not one seed's luck:
    over seeds 0-7 it runs 1.57-2.20 (arm) and 1.65-1.97 (hip); with raw draws it ran 1.40-2.54."""
    ratios, within = [], []
    for seed in range(1, 5):
        t = R.summarise(_trials(paper_like(seed=seed), "squat"), RATE)
        ratios.append(t["across"] / t["within"])
        within.append(t["within"])
    ratios, within = np.array(ratios), np.array(within)
    assert ((ratios > 1.45) & (ratios < 2.3)).all(), ratios
    assert ((ratios.mean(0) > 1.5) & (ratios.mean(0) < 2.0)).all(), ratios.mean(0)
    low, high = np.array(REAL["within"]) * 0.8, np.array(REAL["within"]) * 1.2
    assert ((within > low) & (within < high)).all(), within


def test_paper_like_arm_peak_noise_sway_rests(squats):
    _, t = squats
    assert abs(t["arm_peak_mean"] - REAL["arm_peak"][0]) < 12.0, t["arm_peak_mean"]
    assert 0.7 * REAL["arm_peak"][1] < t["arm_peak_std"] < 1.3 * REAL["arm_peak"][1], t["arm_peak_std"]
    assert ((t["white_noise"] > 0.05) & (t["white_noise"] < 0.1)).all(), t["white_noise"]
    assert ((t["sway"] > 0.3) & (t["sway"] < 1.5)).all(), t["sway"]  # same order as the real 0.85 deg
    assert t["rests"].min() >= 0.29 and np.quantile(t["rests"], 0.2) < 0.65 and t["rests"].max() > 2.0


def test_paper_like_onset_is_visible_and_abrupt(squats):
    data, t = squats
    assert 0.2 < np.median(t["abruptness"]) < 0.5, np.median(t["abruptness"])  # raised cosine ~0.05, real 0.28
    lags = []
    for values, labelled, _ in _trials(data, "squat"):
        found = R.find_repetitions(values[:, 1], RATE)
        for start, end in labelled:
            match = [s for s, e in found if s < end and e > start]
            assert match, "every labelled squat is found by the visible-motion rule"
            lags.append(match[0] - start)
    # the label is where motion shows; up to 0.1 s later where sway or the last motion's settling falls against it
    assert np.median(np.abs(lags)) <= 1 and np.quantile(np.abs(lags), 0.95) <= 10, lags


def test_paper_like_duration_cv_follows_the_phase_speed_variance(squats):
    data, t = squats
    demos = data.demonstrations(label="squat") + data.demonstrations(label="stoop")
    cv = np.std([d.duration for d in demos]) / np.mean([d.duration for d in demos])
    assert 0.055 < cv < 0.075  # std of the speed 0.0622 -> CV of the duration ~6 %
    assert 0.045 < t["duration_cv"] < 0.08


def test_squat_and_stoop_alike_at_20_percent_apart_at_80(squats):
    data, _ = squats
    def at(label, phase):
        return np.array([[np.interp(phase, d.phase.numpy(), d.values[:, j].numpy()) for j in range(2)]
                         for d in data.demonstrations(label=label)])
    for phase, hard in ((0.2, True), (0.8, False)):
        sq, st = at("squat", phase), at("stoop", phase)
        # separation of the class means in units of the pooled within-class std, per joint
        z = np.abs(sq.mean(0) - st.mean(0)) / np.sqrt(0.5 * (sq.var(0) + st.var(0)))
        assert (z < 0.6).all() if hard else (z.max() > 1.0), (phase, z)


def test_paper_like_bad_arguments():
    for seed in (-1, 1.5, True, "0", None):
        with pytest.raises(ValueError, match="seed must be a non-negative integer"):
            paper_like(seed=seed)
    with pytest.raises(ValueError, match="joints must be a sequence"):
        paper_like(joints="hip_flexion_r")
    with pytest.raises(ValueError, match="joints must not repeat"):
        paper_like(joints=("hip_flexion_r", "hip_flexion_r"))
    with pytest.raises(ValueError, match="joints must name at least one of arm_flex_r, hip_flexion_r"):
        paper_like(joints=())
    with pytest.raises(ValueError, match=r"unknown joints \['elbow'\]; available: arm_flex_r"):
        paper_like(joints=("hip_flexion_r", "elbow"))
    with pytest.raises(ValueError, match="joints must be a sequence"):
        paper_like(joints=None)
    assert paper_like(seed=np.int64(3)).counts()["squat"] == 94


# ---------------------------------------------------------------- against the real files

@pytest.fixture(scope="module")
def real():
    from tests.conftest import SHARED_DATA

    if not SHARED_DATA.is_dir():
        pytest.skip(f"real recordings not found at {SHARED_DATA} (set TORCHMOTION_SHARED_DATA to their folder)")
    data = opencap_expert1(SHARED_DATA, columns=("arm_flex_r", "hip_flexion_r"))
    trials = []
    for r in data.recordings:
        if r.meta["label"] == "squat":
            v = r.values.double().numpy()
            trials.append((v, R.find_repetitions(v[:, 1], r.rate), r.subject))
    return R.summarise(trials, RATE)


def test_real_squats_read_as_documented(real):
    assert real["repetitions"] == 10 and real["subjects"] == 1
    np.testing.assert_allclose(real["within"], REAL["within"], atol=0.05)
    assert real["arm_peak_mean"] == pytest.approx(REAL["arm_peak"][0], abs=0.05)
    assert real["arm_peak_std"] == pytest.approx(REAL["arm_peak"][1], abs=0.05)
    assert ((real["white_noise"] > REAL["white_noise"][0]) & (real["white_noise"] < REAL["white_noise"][1])).all()
    assert (real["rests"].min(), real["rests"].max()) == pytest.approx(REAL["rests"], abs=0.005)
    assert np.median(real["abruptness"]) == pytest.approx(REAL["abruptness"], abs=0.01)
    assert real["duration_cv"] == pytest.approx(REAL["duration_cv"], abs=0.001)
    np.testing.assert_allclose(real["sway"], REAL["sway"], atol=0.01)


def test_paper_like_matches_the_real_subject(real, squats):
    _, t = squats
    np.testing.assert_array_less(np.abs(t["within"] / real["within"] - 1), 0.2)
    assert np.quantile(t["rests"], 0.1) < real["rests"].max()  # some motions follow as closely as the real ones
    assert 0.5 < np.median(t["abruptness"]) / np.median(real["abruptness"]) < 2.0
    assert ((t["sway"] / real["sway"] > 0.33) & (t["sway"] / real["sway"] < 3.0)).all()
