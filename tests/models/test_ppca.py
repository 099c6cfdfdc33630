"""PPCA: closed form against an independent float64 NumPy ML model; EM monotone and reaching the closed form."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.models._data import JOINTS2, synthetic_demos
from torchmotion.models import PPCA


def _numpy_ppca_log_lik(train: np.ndarray, test: np.ndarray, m: int) -> np.ndarray:
    """Tipping & Bishop ML solution from the eigendecomposition of the full sample covariance, then the exact
    Gaussian log-density of each held-out demonstration (full covariance, slogdet)."""
    n = train.shape[0]
    Y = train.reshape(n, -1)
    mean = Y.mean(0)
    C = (Y - mean).T @ (Y - mean) / n
    lam, U = np.linalg.eigh(C)
    lam, U = lam[::-1], U[:, ::-1]
    P = Y.shape[1]
    sigma2 = lam[m:].sum() / (P - m)
    W = U[:, :m] * np.sqrt(lam[:m] - sigma2)
    cov = W @ W.T + sigma2 * np.eye(P)
    _, logdet = np.linalg.slogdet(cov)
    R = test.reshape(test.shape[0], -1) - mean
    maha = np.einsum("ip,ip->i", R, np.linalg.solve(cov, R.T).T)
    return -0.5 * (maha + logdet + P * np.log(2 * np.pi))


def test_closed_form_held_out_log_likelihood_matches_numpy():
    Y, dur = synthetic_demos(n=24, N=20)
    train, test = Y[:18], Y[18:]
    model = PPCA(n_latent=3).fit(train, dur[:18], JOINTS2, rate=100.0)
    grid = torch.linspace(0, 1, 20, dtype=torch.float64)
    got = model.log_prob(test, grid)
    want = _numpy_ppca_log_lik(train.numpy(), test.numpy(), 3)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-9)
    assert float(model.duration) == pytest.approx(float(dur[:18].mean()))


def test_em_is_monotone_and_reaches_the_closed_form():
    Y, dur = synthetic_demos(n=20, N=25)
    cf = PPCA(3).fit(Y, dur, JOINTS2, 100.0)
    em = PPCA(3, seed=3).fit(Y, dur, JOINTS2, 100.0, method="em")
    h = np.array(em.log_likelihood_history_)
    assert len(h) > 3 and np.all(np.diff(h) >= -1e-9 * abs(h[-1]))
    assert h[-1] > h[0] + 100  # it started far away (random W) and climbed
    grid = torch.linspace(0, 1, 25, dtype=torch.float64)
    assert float(em.log_prob(Y, grid).sum()) == pytest.approx(float(cf.log_prob(Y, grid).sum()), abs=1e-6)
    W = lambda m: m.table[:, 2:].reshape(-1, 3)  # noqa: E731
    torch.testing.assert_close(W(em) @ W(em).T, W(cf) @ W(cf).T, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(em.noise_covariance, cf.noise_covariance, rtol=1e-7, atol=0)


def test_em_with_missing_samples():
    Y, dur = synthetic_demos(n=20, N=25)
    mask = torch.rand(Y.shape, generator=torch.Generator().manual_seed(1)) > 0.15
    holey = torch.where(mask, Y, torch.tensor(float("nan"), dtype=Y.dtype))
    em = PPCA(3).fit(holey, dur, JOINTS2, 100.0, method="em", mask=mask)
    h = np.array(em.log_likelihood_history_)
    assert np.all(np.diff(h) >= -1e-9 * abs(h[-1]))
    full = PPCA(3).fit(Y, dur, JOINTS2, 100.0)
    grid = torch.linspace(0, 1, 25, dtype=torch.float64)
    # 15 % missing at random: the mean motion and noise level are still recovered
    assert float((em.mean(grid) - full.mean(grid)).abs().max()) < 0.5
    assert float(em.noise_covariance[0]) == pytest.approx(float(full.noise_covariance[0]), rel=0.2)


def test_spline_passes_through_grid_and_derivative_matches_finite_differences():
    Y, dur = synthetic_demos(n=12, N=30)
    for interp in ("cubic", "linear"):
        model = PPCA(3, interpolation=interp).fit(Y, dur, JOINTS2, 100.0)
        grid = torch.linspace(0, 1, 30, dtype=torch.float64)
        H, b = model.basis(grid)
        torch.testing.assert_close(b, Y.mean(0))
        assert H.shape == (30, 2, 3)
        s = torch.tensor([0.123, 0.5071, 0.88], dtype=torch.float64)
        eps = 1e-6
        fd = (model.mean(s + eps) - model.mean(s - eps)) / (2 * eps)
        torch.testing.assert_close(model.mean_derivative(s), fd, rtol=1e-5, atol=1e-5)


def test_bad_input():
    Y, dur = synthetic_demos(n=6, N=20)
    with pytest.raises(ValueError, match="too few"):
        PPCA(5).fit(Y, dur, JOINTS2, 100.0)
    with pytest.raises(ValueError, match="different lengths"):
        PPCA(2).fit([Y[0], Y[1, :15], Y[2]], dur[:3], JOINTS2, 100.0)
    bad = Y.clone()
    bad[2, 4, 1] = float("nan")
    with pytest.raises(ValueError, match=r"NaN in demos \[2\]"):
        PPCA(2).fit(bad, dur, JOINTS2, 100.0)
    with pytest.raises(ValueError, match="closed form cannot handle missing"):
        PPCA(2).fit(bad, dur, JOINTS2, 100.0, mask=~torch.isnan(bad))
    with pytest.raises(ValueError, match="joint_names lists 3"):
        PPCA(2).fit(Y, dur, ("a", "b", "c"), 100.0)
    with pytest.raises(ValueError, match="durations"):
        PPCA(2).fit(Y, -dur, JOINTS2, 100.0)
    with pytest.raises(ValueError, match="interpolation"):
        PPCA(2, interpolation="quintic")
