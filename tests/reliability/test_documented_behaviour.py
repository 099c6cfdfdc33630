"""What README's "Failure behaviour" says the predictor does on inputs it cannot know are wrong: angles in radians
(a UnitsWarning, no error: nothing matches an onset, the stream stays idle) and a motion outside the database (the posterior is
over the known models only: it sums to 1 and picks one of them; the motion still ends)."""

from __future__ import annotations

import math
import warnings

import pytest
import torch

from tests.online.helpers import paper_like_database
from torchmotion.online import MotionPredictor
from torchmotion.online.units import UnitsWarning

KNOWN = ("squat", "stoop", "lift_knee")


def recorded(demos, rest: int = 100, after: int = 300) -> torch.Tensor:
    """Each demonstration between rests of its first and last posture, plus 0.3 deg noise: (B, T, D) float64."""
    T = max(len(d.values) for d in demos) + rest + after
    Y = torch.stack([torch.cat([d.values[:1].double().expand(rest, -1), d.values.double(),
                                d.values[-1:].double().expand(T - rest - len(d.values), -1)]) for d in demos])
    return Y + 0.3 * torch.randn(Y.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(0))


def test_radians_find_no_onset_and_warn():
    data, db = paper_like_database("ppca", KNOWN)
    Y = recorded([d for d in data.demonstrations(label="squat")][:20])
    pred = MotionPredictor(db)
    with torch.no_grad():
        with warnings.catch_warnings():
            warnings.simplefilter("error", UnitsWarning)  # the degrees recordings: no warning
            degrees = pred.run(Y)
        with pytest.warns(UnitsWarning, match="smaller units"):
            radians = pred.run(Y * (math.pi / 180))
    # in degrees the rule finds them (most: a subject's arm posture can be far from the model mean, see
    # tests/online/test_onset.py); in radians it finds none
    assert int(degrees.detected.any(-1).sum()) >= 2
    assert bool(radians.valid_sample.all()) and not bool(radians.active.any())
    assert bool(torch.isnan(radians.phase).all())


def test_an_unknown_motion_gets_a_posterior_over_the_known_models_and_ends():
    data, db = paper_like_database("ppca", KNOWN)
    Y = recorded([d for d in data.demonstrations(label="lift_shoulder")][:6])
    with torch.no_grad():
        out = MotionPredictor(db).run(Y)
    act = out.active
    assert bool(out.detected.any(-1).all())  # taken for a known motion's onset
    posterior = out.log_posterior[act].exp()
    torch.testing.assert_close(posterior.sum(-1), torch.ones(len(posterior), dtype=posterior.dtype))
    assert bool(((out.selected[act] >= 0) & (out.selected[act] < len(KNOWN))).all())
    assert bool(out.ended.any(-1).all()) and not bool(act[:, -1].any())  # every one ends, none still running
