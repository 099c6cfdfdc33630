"""The forecast's band parameter: identity by default, widens only the forecast, never intent or conditioning."""

from __future__ import annotations

import pytest
import torch
from torch.distributions import MixtureSameFamily

from tests.online.helpers import paper_like_database
from tests.online.test_predictor import played
from torchmotion.online import MotionPredictor, OnlineConfig
from torchmotion.online.bands import band_factor, inflate


@pytest.fixture(scope="module")
def db():
    return paper_like_database("ppca")[1]


def _run(database, config, dtype=torch.float64):
    Y, start, n = played(database["squat"], 1.1)
    pred = MotionPredictor(database, config, dtype)
    with torch.no_grad():
        out = pred.run(Y[None].to(dtype))
        state = pred.initial_state(1)
        states = []
        for t in range(Y.shape[0]):
            _, state = pred.step(Y[None, t].to(dtype), state)
            states.append(state)
    return pred, out, states, start, n


@pytest.fixture(scope="module", params=["belief", "iekf_paper"])
def runs(request, db):
    plain = _run(db, OnlineConfig(phase=request.param))
    wide = _run(db, OnlineConfig(phase=request.param, band_knots=(0.2, 0.8), band_scale=(3.0, 1.5),
                                 band_growth=(0.0, 2.0)))
    return request.param, plain, wide


def _components(dist):
    return dist.component_distribution if isinstance(dist, MixtureSameFamily) else dist


def test_identity_band_is_the_old_forecast_exactly(db):
    """No knots: predict returns the conditioned model's own distribution; knots with a = 1, b = 0: the same
    numbers bit for bit (multiplying by 1 is exact)."""
    pred, _, states, start, n = _run(db, OnlineConfig())
    unit = MotionPredictor(db, OnlineConfig(band_knots=(0.5,), band_scale=(1.0,), band_growth=(0.0,)), torch.float64)
    st = states[start + int(0.4 * n)]
    ahead = torch.linspace(0.0, 0.5, 9, dtype=torch.float64)
    a, b = _components(pred.predict(st, ahead)), _components(unit.predict(st, ahead))
    for name in ("loc", "cov_factor", "cov_diag"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    assert torch.equal(pred.predict(st, ahead).mean, unit.predict(st, ahead).mean)


def test_band_widens_only_the_forecast(runs):
    """Same intent posterior, phases, conditioned latent distribution and step outputs; the forecast's means and
    mixture weights are equal, each component's variance is k^2 times the plain one at every future sample."""
    phase, (pred, out, states, start, n), (wpred, wout, wstates, _, _) = runs
    for field in out._fields:
        torch.testing.assert_close(getattr(wout, field), getattr(out, field), rtol=0, atol=0, equal_nan=True,
                                   msg=field)
    t = start + int(0.5 * n)
    st, wst = states[t], wstates[t]
    for field in ("log_posterior", "mu", "Sigma", "speed", "log_belief"):
        assert torch.equal(getattr(st, field), getattr(wst, field)), field
    ahead = torch.linspace(0.0, 0.6, 7, dtype=torch.float64)
    plain, wide = pred.predict(st, ahead), wpred.predict(wst, ahead)
    torch.testing.assert_close(wide.mean, plain.mean, rtol=1e-12, atol=1e-12)
    if phase == "belief":
        torch.testing.assert_close(wide.mixture_distribution.probs, plain.mixture_distribution.probs)
    # the factor by hand: the selected model's progress now, a and b interpolated between (0.2, 3) and (0.8, 1.5)
    sel = int(st.selected[0])
    now = (float(st.clock[0] - 1) - float(st.onset_clock[0]) - float(st.origin[0, sel])) / pred.rate
    p = float(st.speed[0, sel]) * now / float(pred.tables.duration[sel])
    w = (min(max(p, 0.2), 0.8) - 0.2) / 0.6
    a, b = 3.0 + w * (1.5 - 3.0), 0.0 + w * 2.0
    k = (a * (1.0 + b * ahead)).repeat_interleave(pred.tables.n_joints)
    pv, wv = _components(plain).variance, _components(wide).variance
    torch.testing.assert_close(wv, pv * k * k, rtol=1e-10, atol=0)


def test_band_factor_interpolates_and_is_constant_outside():
    knots, a, b = (0.2, 0.5, 0.8), (2.0, 1.0, 3.0), (0.0, 1.0, 0.5)
    ahead = torch.tensor([[0.0, 1.0]], dtype=torch.float64)
    f = lambda p: band_factor(knots, a, b, torch.tensor([p], dtype=torch.float64), ahead)[0]  # noqa: E731
    torch.testing.assert_close(f(0.0), torch.tensor([2.0, 2.0], dtype=torch.float64))  # below the first knot
    torch.testing.assert_close(f(0.35), torch.tensor([1.5, 1.5 * 1.5], dtype=torch.float64))  # halfway 0.2-0.5
    torch.testing.assert_close(f(1.0), torch.tensor([3.0, 4.5], dtype=torch.float64))  # above the last knot
    assert torch.equal(band_factor((), (), (), torch.zeros(1), ahead), torch.ones_like(ahead))


def test_inflate_full_covariance_and_float32():
    from torch.distributions import MultivariateNormal

    L = torch.tensor([[1.0, 0.0, 0.0, 0.0], [0.5, 1.0, 0.0, 0.0], [0.1, 0.2, 1.0, 0.0], [0.0, 0.3, 0.4, 2.0]])
    d = MultivariateNormal(torch.zeros(4), scale_tril=L)
    k = torch.tensor([2.0, 3.0])  # two samples of two joints
    wide = inflate(d, k, 2)
    K = torch.diag(torch.tensor([2.0, 2.0, 3.0, 3.0]))
    torch.testing.assert_close(wide.covariance_matrix, K @ (L @ L.T) @ K)
    assert wide.covariance_matrix.dtype == torch.float32


@pytest.mark.parametrize("fields, match", [
    (dict(band_knots=(0.5,), band_scale=()), "same length"),
    (dict(band_knots=(0.5, 0.2), band_scale=(1.0, 1.0), band_growth=(0.0, 0.0)), "band_knots"),
    (dict(band_knots=(0.5,), band_scale=(0.0,), band_growth=(0.0,)), "band_scale"),
    (dict(band_knots=(0.5,), band_scale=(1.0,), band_growth=(-1.0,)), "band_growth"),
    (dict(band_knots=(0.5,), band_scale=(float("nan"),), band_growth=(0.0,)), "band_scale"),
    (dict(band_knots="0.5"), "band_knots"),
])
def test_bad_band_values_are_named(fields, match):
    with pytest.raises(ValueError, match=match):
        OnlineConfig(**fields)
