"""Calibrating the forecast's bands: the fit recovers a known inflation, the evaluation's forecast applies what the
fit assumes, the coverage counts, the ``calibrate:`` block's checks, and an end-to-end tiny run."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from torchmotion.evaluation import metrics as M
from torchmotion.evaluation.calibration import ForecastSamples, coverage_grid, fit_bands
from torchmotion.evaluation.config import ConfigError, load_config

REPO = Path(__file__).resolve().parents[2]


def _synthetic(n, level, a, b, seed):
    """Gaussian forecast errors whose true std is ``sqrt(a^2 (1 + b tau)^2 V_w + V_b)``."""
    g = torch.Generator().manual_seed(seed)
    within = 0.5 + 1.5 * torch.rand(n, generator=g, dtype=torch.float64)
    between = 0.3 * torch.rand(n, generator=g, dtype=torch.float64)
    ahead = torch.rand(n, generator=g, dtype=torch.float64)  # 0-1 s ahead
    std = (a * a * (1 + b * ahead) ** 2 * within + between).sqrt()
    error = (std * torch.randn(n, generator=g, dtype=torch.float64)).abs()
    return ForecastSamples(error, within, between, ahead, torch.full((n,), level, dtype=torch.float64))


def test_coverage_fast_path_equals_counting():
    s = _synthetic(3000, 0.5, 2.0, 0.5, 0)
    scales = [0.5, 1.0, 1.7, 2.0, 3.3]
    nominal = (0.5, 0.8, 0.95)
    got = coverage_grid(s, scales, 0.5, nominal)
    for i, a in enumerate(scales):
        std = (a * a * (1 + 0.5 * s.ahead) ** 2 * s.within + s.between).sqrt()
        for j, q in enumerate(nominal):
            z = {0.5: 0.6744897501960817, 0.8: 1.2815515655446004, 0.95: 1.959963984540054}[q]
            want = float((s.error <= z * std).double().mean())
            assert float(got[i, j]) == pytest.approx(want, abs=1.0 / len(s))


def test_fit_recovers_a_known_inflation():
    """Two knots with different true (a, b); 20,000 Gaussian elements each: the fit finds them, and the fitted
    bands cover the nominal shares of fresh data from the same law (counted directly)."""
    truth = {0.2: (2.5, 0.0), 0.8: (1.5, 1.0)}
    samples = ForecastSamples.cat([_synthetic(20000, k, a, b, seed=i) for i, (k, (a, b)) in enumerate(truth.items())])
    knots, scale, growth = fit_bands(samples, (0.2, 0.8))
    assert knots == (0.2, 0.8)
    assert scale[0] == pytest.approx(2.5, rel=0.04) and growth[0] <= 0.2
    assert scale[1] == pytest.approx(1.5, rel=0.15) and growth[1] == pytest.approx(1.0, abs=0.35)
    # a scale-only fit at the knot without growth
    _, scale0, growth0 = fit_bands(_synthetic(20000, 0.2, 2.5, 0.0, 7), (0.2,), growths=(0.0,))
    assert scale0[0] == pytest.approx(2.5, rel=0.03) and growth0 == (0.0,)
    for i, (k, a, b) in enumerate(zip(knots, scale, growth)):
        fresh = _synthetic(20000, k, *truth[k], seed=100 + i)
        std = (a * a * (1 + b * fresh.ahead) ** 2 * fresh.within + fresh.between).sqrt()
        for q in (0.5, 0.8, 0.95):
            assert float((fresh.error <= M.z_two_sided(q) * std).double().mean()) == pytest.approx(q, abs=0.015)


def test_fit_needs_elements_and_matching_weights():
    with pytest.raises(ValueError, match="no forecast elements"):
        fit_bands(ForecastSamples.cat([]), (0.5,))
    with pytest.raises(ValueError, match="same length"):
        fit_bands(_synthetic(10, 0.5, 1.0, 0.0, 0), (0.5,), nominal=(0.5, 0.9), weights=(1.0,))


def test_evaluation_forecast_applies_the_fitted_law():
    """instances.forecast_mean_std widens every component of the belief's mixture: its variance is
    ``k^2 V_w + V_b`` with the ``V_w, V_b`` the fit reads (calibration._components); at no band it is the plain
    mixture."""
    from tests.online.helpers import paper_like_database
    from torchmotion.evaluation.calibration import _components
    from torchmotion.evaluation.instances import forecast_mean_std

    _, db = paper_like_database("ppca")
    model = db.models[0]
    rate = float(db.rate)
    snap = {"t": 60, "onset_time": 10.0, "speed": 1.0, "mu": model.prior_mean, "Sigma": model.prior_covariance,
            "belief_points": {"origin": [8.0, 12.0, 20.0], "speed": [1.1, 1.0, 0.9], "weight": [0.5, 0.3, 0.2]}}
    mean, within, between = _components(model, snap, rate)
    m0, s0 = forecast_mean_std(model, snap, rate)
    m1, s1 = forecast_mean_std(model, snap, rate, ((), (), ()))
    assert torch.equal(m0, m1) and torch.equal(s0, s1)
    torch.testing.assert_close(s0 ** 2, within + between, rtol=1e-9, atol=1e-9)
    bands = ((0.2, 0.8), (2.0, 4.0), (0.0, 1.0))
    m2, s2 = forecast_mean_std(model, snap, rate, bands)
    torch.testing.assert_close(m2, m0, rtol=1e-12, atol=1e-12)
    p = 1.0 * (60 - 10.0) / rate / float(model.duration)
    w = (p - 0.2) / 0.6
    a, b = 2.0 + 2.0 * w, w
    ahead = torch.arange(1, mean.shape[0] + 1, dtype=torch.float64)[:, None] / rate
    k = a * (1 + b * ahead)
    torch.testing.assert_close(s2 ** 2, k * k * within + between, rtol=1e-9, atol=1e-9)


def test_prediction_score_counts_every_nominal_band():
    mean = torch.zeros(4, 1)
    truth = torch.tensor([[0.5], [1.0], [2.0], [3.0]])
    s = M.prediction_score(mean, truth, torch.ones(4, 1))
    # z: 0.674 (50 %), 1.28 (80 %), 1.96 (95 %), 2.58 (99 %)
    assert s.covered_at == (1, 2, 2, 3) and s.covered == 2
    assert s.coverage_at() == {0.5: 25.0, 0.8: 50.0, 0.95: 50.0, 0.99: 75.0}
    total = M.aggregate_predictions([s, M.PredictionScore(0, 0.0, 0.0, 0), s])
    assert total.covered_at == (2, 4, 4, 6) and total.n == 8
    assert math.isnan(M.prediction_score(mean, truth).coverage_at()[0.5])  # a point prediction has no band


@pytest.mark.parametrize("block, field", [
    ("{enabled: 1}", "calibrate.enabled"),
    ("{growth: yes please}", "calibrate.growth"),
    ("{levels: [0.5, 0.2]}", "calibrate.levels"),
    ("{levels: [0.0, 0.5]}", "calibrate.levels"),
    ("{nominal: [0.5, 1.2], weights: [1, 1]}", "calibrate.nominal"),
    ("{weights: [1, 1]}", "calibrate.weights"),
    ("{weights: [0, 0, 0]}", "calibrate.weights"),
    ("{enabld: true}", "calibrate.*enabld"),
    ("true", "calibrate"),
])
def test_bad_calibrate_values_name_the_file_and_field(tmp_path, block, field):
    p = tmp_path / "bad.yaml"
    p.write_text(f"calibrate: {block}\n")
    with pytest.raises(ConfigError, match=rf"bad.yaml.*{field}"):
        load_config(p)


def test_calibrate_is_off_by_default_and_on_in_the_paper_config():
    assert load_config(None)["calibrate"]["enabled"] is False
    assert load_config(REPO / "configs" / "paper.yaml")["calibrate"]["enabled"] is True


def test_tiny_run_calibrates_on_another_subject_and_keeps_the_means():
    """Per fold and model type the bands are fitted on the inner subject (not the reported one); the framework's
    MAE and element counts equal the uncalibrated ones (only the bands change)."""
    from torchmotion.evaluation.experiments import run_experiments

    cfg = load_config(REPO / "configs" / "paper.yaml", mode="tiny")
    cfg["evaluation"].update(max_recordings=2, max_train_demos=20, compare_phase=[], baselines=["hold_last"])
    state = run_experiments(cfg, progress=False)
    for kind in cfg["models"]:
        fits = state.calibration[kind]
        assert set(fits) == set(state.info["folds"])
        for fold, fit in fits.items():
            assert not fit["inner"].startswith(fold)  # calibrated on another subject
        calibrated = [r for r in state.instances[kind] if "framework_uncalibrated" in r]
        assert calibrated or all("scale" not in f for f in fits.values())
        for r in calibrated:
            a, b = r["framework"], r["framework_uncalibrated"]
            assert a.n == b.n and a.abs_error_sum == b.abs_error_sum
