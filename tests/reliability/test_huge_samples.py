"""Finite but absurd angles (a sensor's garbage word read as a float): beyond ``sample_limit`` (finfo.max ** 0.25)
a sample is skipped and flagged like inf, in float32 and float64. In float32 a 1e30-degree sample in mid-motion
made the intent's Gram matrix overflow (its square is 1e60) and the posterior NaN for the rest of the motion."""

from __future__ import annotations

import pytest
import torch

from tests.online.helpers import paper_like_database
from tests.reliability.test_nan_gap import played
from torchmotion.online import LiveMotionPredictor, MotionPredictor
from torchmotion.online.predictor import sample_limit


def test_sample_limit_is_the_fourth_root_of_the_largest_float():
    assert sample_limit(torch.float32) == pytest.approx(4.29e9, rel=1e-2)
    assert sample_limit(torch.float64) == pytest.approx(1.16e77, rel=1e-2)


@pytest.mark.parametrize("dtype, value", [(torch.float32, 1e30), (torch.float32, 1e10), (torch.float64, 1e200)])
def test_an_absurd_sample_in_mid_motion_is_skipped_and_the_posterior_stays_a_distribution(dtype, value):
    db = paper_like_database("ppca")[1]
    pred = MotionPredictor(db, dtype=dtype)
    Y = played(db["squat"], 1.0, 60, 60, seed=1).to(dtype)
    with torch.no_grad():
        clean = pred.run(Y[None])
    t = int(torch.nonzero(clean.active[0]).flatten()[len(torch.nonzero(clean.active[0])) // 2])  # mid-motion
    Y[t:t + 5, 0] = value  # one joint only: the sample is still finite
    assert bool(torch.isfinite(Y).all())
    with torch.no_grad():
        out = pred.run(Y[None])
    act = out.active[0]
    assert bool(act[t:t + 5].all())
    assert bool(torch.isfinite(out.log_posterior[0][act]).all())
    total = out.log_posterior[0][act].double().exp().sum(-1)
    torch.testing.assert_close(total, torch.ones_like(total), rtol=0, atol=1e-3 if dtype == torch.float32 else 1e-9)
    assert not bool(out.valid_sample[0, t:t + 5].any()) and bool(out.valid_sample[0, :t].all())
    assert bool(out.ended[0].any())  # the squat still ends


def test_live_push_flags_an_absurd_sample():
    db = paper_like_database("ppca")[1]
    live = LiveMotionPredictor(MotionPredictor(db, dtype=torch.float32))
    assert not bool(live.push(torch.tensor([1e20, 0.0])).valid_sample)
    assert bool(live.push(torch.tensor([4e9, 0.0])).valid_sample)  # large, but computable in float32
    assert int(live.state.count[0]) == 1
