"""The coverage of the forecast's bands in the tuning scores, against a direct count, and its reliability figure."""

from __future__ import annotations

import pytest
import torch

from torchmotion.evaluation.metrics import NOMINAL, z_two_sided
from torchmotion.training.figures import reliability_figure
from torchmotion.training.objective import EpisodeResult
from torchmotion.training.scoring import LevelScores


def _result(mean, std, active):
    B, M = mean.shape[0], 2
    zeros = torch.zeros(B, dtype=mean.dtype)
    return EpisodeResult(nlpd=zeros + 1.0, cross_entropy=zeros, correct=torch.ones(B, dtype=torch.bool), rmse=zeros,
                         speed=torch.ones(B, M), log_posterior=torch.zeros(B, M), mean=mean, std=std, active=active)


def test_coverage_counts_the_finite_future_elements_inside_each_band_per_level():
    g = torch.Generator().manual_seed(0)
    B, F, D = 6, 40, 2
    mean = torch.randn(B, F, D, generator=g, dtype=torch.float64)
    std = torch.rand(B, F, D, generator=g, dtype=torch.float64) + 0.5
    truth = mean + std * 1.5 * torch.randn(B, F, D, generator=g, dtype=torch.float64)
    mean[:, 30:] = float("nan")  # padding of the shorter futures
    std[:, 30:] = float("nan")
    active = torch.tensor([True, True, True, True, False, True])  # pair 4: no motion found, not scored
    progress = torch.tensor([0.2, 0.2, 0.5, 0.8, 0.2, 0.5], dtype=torch.float64)
    scores = LevelScores((0.2, 0.5, 0.8))
    scores.update(_result(mean, std, active), progress, truth)
    out = scores.compute()
    for q in NOMINAL:
        z = z_two_sided(q)
        for suffix, rows in (("", [0, 1, 2, 3, 5]), ("_20", [0, 1]), ("_50", [2, 5]), ("_80", [3])):
            inside = total = 0
            for b in rows:
                for f in range(30):
                    for d in range(D):
                        total += 1
                        inside += abs(float(truth[b, f, d] - mean[b, f, d])) <= z * float(std[b, f, d])
            assert out[f"coverage_{round(100 * q)}{suffix}"] == pytest.approx(inside / total, abs=1e-12)


def test_calibrated_gaussian_forecasts_cover_their_nominal_level():
    g = torch.Generator().manual_seed(1)
    B, F, D = 50, 200, 2
    mean = torch.zeros(B, F, D, dtype=torch.float64)
    std = torch.rand(B, F, D, generator=g, dtype=torch.float64) * 3 + 0.1
    truth = std * torch.randn(B, F, D, generator=g, dtype=torch.float64)
    scores = LevelScores((0.2,))
    scores.update(_result(mean, std, torch.ones(B, dtype=torch.bool)), torch.full((B,), 0.2), truth)
    out = scores.compute()
    for q in NOMINAL:  # 20,000 elements: the binomial standard error is below 0.004
        assert out[f"coverage_{round(100 * q)}"] == pytest.approx(q, abs=0.015)


def test_reliability_figure_has_a_line_per_level_and_needs_coverage():
    scores = {f"coverage_{round(100 * q)}{s}": q for q in NOMINAL for s in ("", "_20", "_50", "_80")}
    fig = reliability_figure(scores, (0.2, 0.5, 0.8))
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["perfect calibration", "all pairs", "20 % progress", "50 % progress", "80 % progress"]
    assert fig.axes[0].get_xlabel().startswith("nominal level")
    assert reliability_figure({"nlpd": 1.0}) is None
