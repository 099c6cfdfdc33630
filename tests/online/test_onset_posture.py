"""``onset_posture="relative"``: the onset rows compare displacements, so a person's rest posture does not matter.

The sample ``window`` samples back is subtracted from every sample and each model mean less its own mean as many
samples back is the reference: a constant offset of the whole stream cancels in the first (up to round-off), the
DTW then sees the same signal, and the same onsets are found. The study's ``"absolute"`` rule compares postures
and misses a person who stands differently from the training subjects.
"""

from __future__ import annotations

import pytest
import torch

from tests.online.helpers import motion_recordings, paper_like_database
from torchmotion.online import MotionPredictor, OnlineConfig


@pytest.fixture(scope="module")
def db():
    return paper_like_database("ppca")


def _onsets(out, b: int = 0) -> list[int]:
    return [int(out.onset[b, t]) for t in torch.nonzero(out.detected[b]).flatten()]


def test_relative_reference_is_each_mean_less_its_mean_a_window_before(db):
    _, database = db
    X = OnlineConfig().window
    absolute = MotionPredictor(database, OnlineConfig(onset_posture="absolute")).tables
    relative = MotionPredictor(database, OnlineConfig(onset_posture="relative")).tables
    assert torch.equal(relative.reference_mask, absolute.reference_mask)
    for m in range(absolute.n_models):
        ref = absolute.reference[m, absolute.reference_mask[m]]
        n = ref.shape[0]
        expected = torch.stack([ref[j] - ref[max(j - X, 0)] for j in range(n)])
        torch.testing.assert_close(relative.reference[m, :n], expected, rtol=0, atol=1e-12)


def test_a_rest_posture_far_from_the_models_is_still_detected(db):
    """Three recordings, each shifted so that it rests 2.5 times the database's spread per joint (about 70 / 25
    degrees) below every posture of the models' means: the relative rule finds the same onsets as on the unshifted
    stream; the absolute rule misses most and finds the others 18-40 samples later."""
    data, database = db
    recs = motion_recordings(data)[::9][:3]
    T = min(r.values.shape[0] for r in recs)
    Y = torch.stack([r.values[:T] for r in recs]).double()
    relative = MotionPredictor(database, OnlineConfig(onset_posture="relative"))
    absolute = MotionPredictor(database, OnlineConfig(onset_posture="absolute"))
    tables = absolute.tables
    lowest = tables.reference.masked_fill(~tables.reference_mask[..., None], float("inf")).amin((0, 1))
    # each stream's rest (its first 20 samples) moved 2.5 spreads below every posture of the models' means
    shift = (lowest - 2.5 * tables.joint_spread - Y[:, :20].mean(1))[:, None, :]
    with torch.no_grad():
        plain, shifted = relative.run(Y), relative.run(Y + shift)
        shifted_absolute = absolute.run(Y + shift)
    n_truth = n_absolute = 0
    for b, r in enumerate(recs):
        segments = [(s.start, s.end) for s in r.segments if s.end <= T]
        n_truth += len(segments)
        assert _onsets(shifted, b) == _onsets(plain, b)
        for start, end in segments:  # the evaluation's P+: inside the labelled motion or up to 30 samples before
            found = [o for o in _onsets(plain, b) if start - 30 <= o < end]
            assert found, (b, start, end, _onsets(plain, b))
            late = [o for o in _onsets(shifted_absolute, b) if start - 30 <= o < end]
            n_absolute += bool(late)
            # where the posture rule finds one at all, it is once the stream has risen into the models' range
            assert all(o >= found[0] + 10 for o in late), (b, start, found, late)
    assert n_absolute <= n_truth // 2  # (measured: 2 of 6)
    assert n_truth >= 3


def test_after_a_motion_the_onset_rows_decide_as_a_fresh_predictor(db):
    """The posture a new onset is measured from never reaches back into the motion that just ended: from the
    sample after a motion's end, the onsets are those of a predictor started fresh there (its clocks advanced to
    that sample, so that the rule's every-10-samples schedule is the same)."""
    data, database = db
    rec = motion_recordings(data)[0]
    Y = rec.values.double()[None]
    pred = MotionPredictor(database)
    with torch.no_grad():
        whole = pred.run(Y)
        k = int(torch.nonzero(whole.ended[0])[0]) + 1
        fresh = pred.initial_state(1)
        fresh = fresh._replace(clock=fresh.clock + k, count=fresh.count + k, min_start=fresh.min_start + k)
        late = pred.run(Y[:, k:], fresh)
    assert len(_onsets(whole)) >= 2 and _onsets(late)  # the comparison sees a second motion
    assert torch.equal(late.detected[0], whole.detected[0, k:])
    assert torch.equal(late.onset[0][late.detected[0]], whole.onset[0, k:][late.detected[0]])


def test_unknown_onset_posture_is_refused():
    with pytest.raises(ValueError, match="onset_posture"):
        OnlineConfig(onset_posture="offset")
