"""Thresholds in the data's units: the same stream and database in radians decide as in degrees; mismatched
units are a warning, not a silent miss."""

from __future__ import annotations

import math
import warnings

import pytest
import torch

from tests.online.helpers import aligned, motion_recordings
from torchmotion.models import MotionDatabase
from torchmotion.online import MotionPredictor, OnlineConfig
from torchmotion.online.units import UnitsWarning


def _database(data, scale: float):
    al = {}
    for label in ("squat", "stoop"):
        values, durations = aligned([d for d in data.demonstrations(label=label) if d.subject != "S1"])
        al[label] = (values * scale, durations)
    return MotionDatabase.from_aligned(al, model="ppca", joint_names=data.joint_names, rate=data.rate, n_latent=5)


@pytest.fixture(scope="module")
def both():
    from torchmotion.datasets import paper_like

    data = paper_like(seed=0)
    recs = [r for r in motion_recordings(data) if r.subject == "S1"][:2]
    Y = torch.stack([r.values[:700] for r in recs]).double()
    return data, Y, _database(data, 1.0), _database(data, math.pi / 180)


@pytest.mark.parametrize("phase", ["belief", "iekf_paper"])
def test_radians_decide_as_degrees(both, phase):
    data, Y, db_deg, db_rad = both
    cfg = OnlineConfig(phase=phase)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("error", UnitsWarning)  # matching units: no warning
        deg = MotionPredictor(db_deg, cfg, torch.float64).run(Y)
        rad = MotionPredictor(db_rad, cfg, torch.float64).run(Y * (math.pi / 180))
    assert int(deg.detected.sum()) >= 2
    for field in ("detected", "active", "ended", "onset", "selected"):
        assert torch.equal(getattr(deg, field), getattr(rad, field)), field
    on = deg.active
    torch.testing.assert_close(rad.phase[on], deg.phase[on], atol=1e-6, rtol=0)
    torch.testing.assert_close(rad.mean[on] * (180 / math.pi), deg.mean[on], atol=1e-3, rtol=1e-4)


def test_study_thresholds_in_degrees_miss_a_radians_stream_with_a_warning(both):
    """A radians stream against a degrees database is flagged (and nothing is found in it); a degrees stream against
    a radians database too."""
    data, Y, db_deg, db_rad = both
    pred = MotionPredictor(db_deg, OnlineConfig(), torch.float64)
    with pytest.warns(UnitsWarning, match="smaller units"):
        out = pred.run(Y * (math.pi / 180))
    assert int(out.detected.sum()) == 0
    with pytest.warns(UnitsWarning, match="larger units"):
        MotionPredictor(db_rad, OnlineConfig(), torch.float64).run(Y)


def test_a_long_rest_around_one_motion_is_not_flagged(both):
    """Most samples at rest, one motion: the 5-95 % range is the rest's noise, but the motion spans the database's
    range, so the units are the database's (the small-units test reads the whole range)."""
    from tests.online.test_predictor import played

    data, Y, db_deg, _ = both
    motion, _, _ = played(db_deg["squat"], 1.0, rest_before=600, rest_after=600)
    pred = MotionPredictor(db_deg, OnlineConfig(), torch.float64)
    assert pred.check_units(motion[None]) is None
    assert pred.check_units(motion[None] * (math.pi / 180)) is not None
