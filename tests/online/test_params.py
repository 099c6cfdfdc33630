"""The one parameter set (online/params.py): constraints, units, and what the predictor computes from it."""

from __future__ import annotations

import copy
import math

import pytest
import torch

from tests.online.helpers import paper_like_database
from torchmotion.online import MotionPredictor, OnlineConfig
from torchmotion.online.params import PARAMETER_NAMES, OnlineParameters


@pytest.fixture(scope="module")
def db():
    return paper_like_database("ppca")


def test_values_are_the_config_and_positive_whatever_the_raw_value():
    cfg = OnlineConfig()
    p = OnlineParameters.from_config(cfg, rate=100.0, dtype=torch.float64)
    v = p.values()
    assert v["process_noise"] == pytest.approx(cfg.process_noise * 100.0, rel=1e-12)  # per second
    for name in PARAMETER_NAMES:
        want = getattr(cfg, name) * (100.0 if name == "process_noise" else 1.0)
        assert v[name] == pytest.approx(want, rel=1e-12), name
    assert p.config_values()["process_noise"] == pytest.approx(cfg.process_noise, rel=1e-12)
    # the parameters new to the predictor start at raw 0: their defaults are exact
    assert float(p.raw_observation_noise_scale) == 0.0 and float(p.belief_obs_weight) == 0.1
    with torch.no_grad():
        for name in PARAMETER_NAMES:
            getattr(p, f"raw_{name}").fill_(-800.0)
    assert all(float(p.value(n)) >= 0 for n in PARAMETER_NAMES)
    p.set_values(gamma=3.0, process_noise=0.002)
    assert float(p.gamma) == pytest.approx(3.0) and float(p.process_noise_per_sample) == pytest.approx(2e-5)
    with pytest.raises(ValueError, match="gamma"):
        p.set_values(gamma=0.0)
    with pytest.raises(ValueError, match="unknown"):
        OnlineParameters.from_config(cfg, 100.0, tune=("Q",))
    with pytest.raises(ValueError, match="observation_noise_scale"):
        OnlineConfig(observation_noise_scale=-1.0)


def test_predictor_reads_its_parameters(db):
    _, database = db
    pred = MotionPredictor(copy.deepcopy(database).double())
    assert isinstance(pred.params, OnlineParameters)
    names = sorted(n for n, _ in pred.named_parameters())
    assert names == sorted(f"params.raw_{n}" for n in PARAMETER_NAMES)
    assert float(pred.process_noise) == pytest.approx(OnlineConfig().process_noise, rel=1e-12)


def test_sigma_y_scale_and_p0_refresh_equal_a_predictor_built_with_them(db):
    """Changing the parameters and refreshing gives the predictor built from a config with those values, and
    the Sigma_y scale reaches the outputs through the tables (a gradient)."""
    data, database = db
    database = copy.deepcopy(database).double()
    rec = next(r for r in data.recordings if r.segments)
    Y = rec.values[None, :300].double()
    built = MotionPredictor(database, OnlineConfig(observation_noise_scale=2.5, initial_variance=0.01))
    pred = MotionPredictor(database)
    pred.params.set_values(observation_noise_scale=2.5, initial_variance=0.01)
    pred.refresh()
    with torch.no_grad():
        a, b = built.run(Y), pred.run(Y)
    for name, x, y in zip(a._fields, a, b):
        assert torch.allclose(x.double(), y.double(), rtol=1e-9, atol=1e-12, equal_nan=True), name
    default = MotionPredictor(database)
    with torch.no_grad():
        c = default.run(Y)
    assert not torch.allclose(a.std, c.std, equal_nan=True)
    pred.refresh()
    out = pred.run(Y)
    act = out.active[0]
    out.std[0, act].sum().backward()
    g = pred.params.raw_observation_noise_scale.grad
    assert g is not None and math.isfinite(float(g)) and float(g) > 0


def test_parameters_read_follow_the_pipeline():
    from torchmotion.online import OnlineConfig
    from torchmotion.online.params import parameters_read

    shared = ("conditioning_noise", "initial_variance", "observation_noise_scale")
    assert parameters_read(OnlineConfig()) == shared + ("belief_obs_weight",)
    assert parameters_read(OnlineConfig(phase="iekf_paper")) == ("process_noise", "noise_scale") + shared
    soft = OnlineConfig(onset="soft_dtw")
    assert "gamma" in parameters_read(soft) and "gamma" not in parameters_read(soft, onset_detected=False)
