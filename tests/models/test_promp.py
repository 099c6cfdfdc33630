"""ProMP: bases, ridge regression per demonstration, EM; golden comparison with movement-primitives."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tests.models._data import JOINTS2, synthetic_demos
from torchmotion.models import ProMP
from torchmotion.models.promp import default_width, promp_basis

GOLDEN = Path(__file__).resolve().parents[1] / "assets" / "golden" / "promp_movement_primitives.npz"


def test_bases_are_normalised_with_analytic_derivative():
    c = torch.linspace(0, 1, 10, dtype=torch.float64)
    s = torch.rand(50, dtype=torch.float64)
    phi, dphi = promp_basis(s, c, default_width(10), derivative=True)
    torch.testing.assert_close(phi.sum(-1), torch.ones(50, dtype=torch.float64))
    fd = (promp_basis(s + 1e-6, c, default_width(10))[0] - promp_basis(s - 1e-6, c, default_width(10))[0]) / 2e-6
    torch.testing.assert_close(dphi, fd, rtol=1e-5, atol=1e-5)
    # against the textbook quotient form, written out in NumPy
    g = np.exp(-((s.numpy()[:, None] - c.numpy()) ** 2) / (2 * default_width(10)))
    np.testing.assert_allclose(phi.numpy(), g / g.sum(1, keepdims=True), rtol=1e-12)


def test_block_diagonal_basis():
    Y, dur = synthetic_demos(n=6, N=20)
    model = ProMP(n_basis=5).fit(Y, dur, JOINTS2, 100.0)
    H, b = model.basis(torch.tensor([0.3], dtype=torch.float64))
    assert H.shape == (1, 2, 10) and torch.equal(b, torch.zeros(1, 2, dtype=torch.float64))
    assert torch.equal(H[0, 0, 5:], torch.zeros(5, dtype=torch.float64))
    torch.testing.assert_close(H[0, 0, :5], H[0, 1, 5:])


def test_ridge_weights_and_gaussian_fit_match_numpy():
    Y, dur = synthetic_demos(n=9, N=25)
    model = ProMP(n_basis=6, ridge=1e-3, covariance_jitter=0.0).fit(Y, dur, JOINTS2, 100.0)
    s = np.linspace(0, 1, 25)
    c = np.linspace(0, 1, 6)
    g = np.exp(-((s[:, None] - c) ** 2) / (2 * default_width(6)))
    Phi = g / g.sum(1, keepdims=True)
    A = Phi.T @ Phi + 1e-3 * np.eye(6)
    W = np.stack([np.concatenate([np.linalg.solve(A, Phi.T @ y[:, d]) for d in range(2)]) for y in Y.numpy()])
    np.testing.assert_allclose(model.weights_.numpy(), W, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(model.prior_mean.numpy(), W.mean(0), rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(model.prior_covariance.numpy(), np.cov(W.T, bias=True), rtol=1e-7, atol=1e-8)
    resid = Y.numpy() - np.stack([np.stack([Phi @ w[d * 6:(d + 1) * 6] for d in range(2)], -1) for w in W])
    np.testing.assert_allclose(model.noise_covariance.numpy(), (resid**2).mean((0, 1)), rtol=1e-8)


def test_em_monotone_and_improves_the_marginal_likelihood():
    Y, dur = synthetic_demos(n=12, N=30)
    cf = ProMP(n_basis=8).fit(Y, dur, JOINTS2, 100.0)
    em = ProMP(n_basis=8, em_iterations=60).fit(Y, dur, JOINTS2, 100.0, method="em")
    h = np.array(em.log_likelihood_history_)
    assert len(h) > 2 and np.all(np.diff(h) >= -1e-9 * abs(h[-1]))
    grid = torch.linspace(0, 1, 30, dtype=torch.float64)
    assert float(em.log_prob(Y, grid).sum()) > float(cf.log_prob(Y, grid).sum())


def test_em_with_missing_samples():
    Y, dur = synthetic_demos(n=12, N=30)
    mask = torch.rand(Y.shape, generator=torch.Generator().manual_seed(4)) > 0.2
    holey = torch.where(mask, Y, torch.tensor(float("nan"), dtype=Y.dtype))
    em = ProMP(n_basis=8, em_iterations=60).fit(holey, dur, JOINTS2, 100.0, method="em", mask=mask)
    h = np.array(em.log_likelihood_history_)
    assert np.all(np.diff(h) >= -1e-9 * abs(h[-1]))
    full = ProMP(n_basis=8, em_iterations=60).fit(Y, dur, JOINTS2, 100.0, method="em")
    grid = torch.linspace(0, 1, 30, dtype=torch.float64)
    assert float((em.mean(grid) - full.mean(grid)).abs().max()) < 0.5
    with pytest.raises(ValueError, match="closed form cannot handle missing"):
        ProMP(n_basis=8).fit(holey, dur, JOINTS2, 100.0, mask=mask)


@pytest.mark.skipif(not GOLDEN.exists(), reason="golden file not generated")
def test_matches_movement_primitives_golden():
    gold = np.load(GOLDEN)
    Y = torch.from_numpy(gold["demos"])
    K = int(gold["n_basis"])
    model = ProMP(n_basis=K, ridge=float(gold["ridge"]), covariance_jitter=float(gold["covariance_jitter"]))
    model.fit(Y, torch.ones(Y.shape[0], dtype=torch.float64), JOINTS2, 100.0)
    grid = torch.linspace(0, 1, int(gold["n_query"]), dtype=torch.float64)
    np.testing.assert_allclose(model.weights_.numpy(), gold["weights"], rtol=1e-6, atol=1e-6)
    mean, var = model.predict_mean_var(grid, observation_noise=False)
    np.testing.assert_allclose(mean.numpy(), gold["mean"], rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(var.numpy(), gold["var"], rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(model.mean_derivative(grid).numpy(), gold["mean_velocity"], rtol=1e-6, atol=1e-6)
    # conditioning on via-points with the observation noise as their covariance
    np.testing.assert_allclose(model.noise_covariance.numpy(), gold["noise"], rtol=1e-8)
    cond, _ = model.condition(torch.from_numpy(gold["via_phases"]), torch.from_numpy(gold["via_values"]))
    c_mean, c_var = cond.predict_mean_var(grid, observation_noise=False)
    np.testing.assert_allclose(cond.prior_mean.numpy(), gold["cond_weight_mean"], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(c_mean.numpy(), gold["cond_mean"], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(c_var.numpy(), gold["cond_var"], rtol=1e-5, atol=1e-7)


def test_basis_without_max_shift_equals_shifted_where_safe():
    """ProMP skips the softmax max shift only when shift_free proves the largest term cannot underflow."""
    from torchmotion.models.promp import default_width, promp_basis, shift_free

    s = torch.linspace(0, 1, 401, dtype=torch.float64)
    for K in (2, 5, 20, 50):
        centers = torch.linspace(0, 1, K, dtype=torch.float64)
        width = default_width(K)
        assert shift_free(K, width)
        for dtype in (torch.float64, torch.float32):
            a, da = promp_basis(s.to(dtype), centers.to(dtype), width, derivative=True)
            b, db = promp_basis(s.to(dtype), centers.to(dtype), width, derivative=True, shift=False)
            torch.testing.assert_close(b, a)
            torch.testing.assert_close(db, da)
    assert not shift_free(20, default_width(20) / 100)  # narrow bases would underflow without the shift
