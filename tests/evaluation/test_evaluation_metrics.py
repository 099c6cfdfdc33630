"""The study's counting rules on hand-made cases whose answers are worked out by hand."""

import math

import pytest
import torch

from torchmotion.evaluation import metrics as M


SEGMENTS = [(100, 250), (400, 560)]


def test_onset_five_samples_late_is_correct_with_error_five():
    c = M.onset_counts([105, 398], SEGMENTS, tolerance=10)
    assert (c.true_positives, c.false_positives, c.missed) == (2, 0, 0)
    assert c.mean_abs_error == pytest.approx((5 + 2) / 2)
    assert c.p_plus == 100.0 and c.p_minus == 0.0 and c.n_minus == 0.0


def test_onset_extra_detections_are_false_positives_and_missed_segments_false_negatives():
    # 50: during the rest before the first motion (outside tolerance); 120 and 180 both inside segment 1:
    # the nearer (120) is the P+, 180 a P-. Segment 2 has none: N-.
    c = M.onset_counts([50, 180, 120], SEGMENTS, tolerance=10)
    assert (c.n_segments, c.true_positives, c.false_positives, c.missed) == (2, 1, 2, 1)
    assert c.mean_abs_error == 20.0
    assert (c.p_plus, c.p_minus, c.n_minus) == (50.0, 100.0, 50.0)


def test_onset_tolerance_window_before_the_label():
    assert M.match_onsets([91], SEGMENTS, tolerance=10) == [91, None]
    assert M.match_onsets([89], SEGMENTS, tolerance=10) == [None, None]
    # end is exclusive: a detection at 250 is outside segment 1.
    assert M.match_onsets([250], SEGMENTS, tolerance=0) == [None, None]


def test_onset_detection_in_overlapping_windows_goes_to_nearest_label():
    # segment 1 ends at 250, tolerance reaches back to 240 for a segment starting at 260
    assert M.match_onsets([245], [(100, 250), (260, 300)], tolerance=20) == [None, 245]


def test_onset_counts_add_up_over_recordings():
    a = M.onset_counts([105], SEGMENTS, 10)
    b = M.onset_counts([100, 400, 700], SEGMENTS, 10)
    total = a + b
    assert (total.n_segments, total.true_positives, total.false_positives, total.missed) == (4, 3, 1, 1)
    assert total.mean_abs_error == pytest.approx(5 / 3)


def test_detected_onsets_from_predictor_outputs():
    active = torch.tensor([0, 0, 1, 1, 1, 0, 0, 1, 1, 0], dtype=torch.bool)
    onset = torch.tensor([-1, -1, 0, 0, 0, -1, -1, 5, 5, -1])
    assert M.detected_onsets(active, onset) == [0, 5]
    with pytest.raises(ValueError, match="same length"):
        M.detected_onsets(active, onset[:3])


def test_iekf_failed_run_counted_once_and_nan_fails():
    final = torch.tensor([1.0, 0.95, 0.69, 0.7, float("nan")])
    runs = M.iekf_success(final)
    assert (runs.runs, runs.failures) == (5, 2)
    assert runs.success_rate == pytest.approx(60.0)
    # the study's numbers: 14 failures out of 188 runs
    study = M.iekf_success(torch.cat([torch.ones(174), torch.full((14,), 0.5)]))
    assert study.success_rate == pytest.approx(92.553, abs=1e-3)


def test_cumulative_distance_with_padding_mask():
    curve = torch.tensor([[1.0, 1.2, 1.1, 9.0], [0.5, 0.5, 0.5, 0.5]])
    ref = torch.tensor([[1.0, 1.0, 1.0, 0.0], [1.0, 1.0, 1.0, 1.0]])
    mask = torch.tensor([[1, 1, 1, 0], [1, 1, 1, 1]], dtype=torch.bool)
    assert torch.allclose(M.cumulative_distance(curve, ref, mask), torch.tensor([0.3, 2.0]))
    assert torch.allclose(M.cumulative_distance(curve[1], ref[1]), torch.tensor(2.0))
    with pytest.raises(ValueError, match="shape"):
        M.cumulative_distance(curve, ref[:, :2])


def test_intent_table_accuracy_and_overall():
    status = [M.REGISTERED] * 5 + [M.ONSET_FAILURE, M.IEKF_FAILURE, M.IEKF_FAILURE]
    correct = [True, True, True, False, True, True, True, False]  # correct on failures must not count
    t = M.intent_table(status, correct)
    assert (t.instances, t.onset_failures, t.iekf_failures, t.registered, t.correct) == (8, 1, 2, 5, 4)
    assert t.accuracy == 80.0 and t.overall == 50.0
    # the study's PPCA column: 435 correct of 500 registered of 564 instances
    s = M.IntentTable(564, 40, 24, 500, 435)
    assert round(s.accuracy) == 87 and round(s.overall) == 77
    with pytest.raises(ValueError, match="unknown instance status"):
        M.intent_table(["ok"], [True])


def test_prediction_score_uses_the_shorter_trajectory_once():
    mean = torch.tensor([[0.0, 10.0], [1.0, 10.0], [2.0, 10.0]])
    truth = torch.tensor([[1.0, 12.0], [1.0, 6.0]])
    s = M.prediction_score(mean, truth)
    assert s.n == 4 and s.mae == pytest.approx((1 + 2 + 0 + 4) / 4)
    assert math.isnan(s.nlpd) and s.covered == 0


def test_prediction_nlpd_and_coverage_match_a_closed_form():
    mean = torch.zeros(3, 1)
    truth = torch.tensor([[0.0], [1.0], [3.0]])
    std = torch.full((3, 1), 1.5)
    s = M.prediction_score(mean, truth, std)
    expected = sum(0.5 * math.log(2 * math.pi * 1.5**2) + 0.5 * (y / 1.5) ** 2 for y in (0.0, 1.0, 3.0)) / 3
    assert s.nlpd == pytest.approx(expected)
    assert s.covered == 2 and s.coverage == pytest.approx(200 / 3)  # 3 > 1.96 * 1.5
    pooled = M.aggregate_predictions([s, M.prediction_score(mean[:1], truth[:1] + 2, std[:1])])
    assert pooled.n == 4 and pooled.mae == pytest.approx((0 + 1 + 3 + 2) / 4)
    with pytest.raises(ValueError, match="same D"):
        M.prediction_score(torch.zeros(3, 2), torch.zeros(3, 1))
