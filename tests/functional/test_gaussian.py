"""psd_safe_cholesky and the linear-Gaussian marginal against NumPy float64 full-covariance computations."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from tests.models._data import one_thread  # noqa: F401  (autouse: single-threaded LAPACK)
from tests.functional.gaussian_problems import BATCH_SHAPES, random_kron_basis, random_problem
from torchmotion import settings
from torchmotion.functional import (
    NotPSDError,
    NumericalWarning,
    linear_gaussian_log_prob,
    linear_gaussian_mean_var,
    linear_gaussian_moments,
    marginal,
    psd_safe_cholesky,
)

def _problem(batch, T, D, m, dtype=torch.float64, seed=0):
    mu, Sigma, H, b, noise, y = random_problem(batch, T, D, m, dtype, seed, y_scale=2.0)
    return H, b, mu, Sigma, noise, y


def _numpy_log_prob(y, H, b, mu, Sigma, noise):
    """Independent float64 reference: build the full covariance, slogdet and solve."""
    T, D, m = H.shape
    Hf = H.reshape(T * D, m)
    mean = Hf @ mu + b.reshape(-1)
    cov = Hf @ Sigma @ Hf.T + np.diag(np.tile(noise, T))
    r = y.reshape(-1) - mean
    _, logdet = np.linalg.slogdet(cov)
    return -0.5 * (r @ np.linalg.solve(cov, r) + logdet + T * D * np.log(2 * np.pi))


def test_cholesky_exact_when_pd():
    A = torch.tensor([[4.0, 2.0], [2.0, 3.0]], dtype=torch.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        L = psd_safe_cholesky(A)
    torch.testing.assert_close(L, torch.linalg.cholesky(A))


def test_cholesky_jitters_only_failed_members():
    good = torch.tensor([[2.0, 1.0], [1.0, 2.0]], dtype=torch.float64)
    singular = torch.tensor([[1.0, 1.0], [1.0, 1.0]], dtype=torch.float64)
    A = torch.stack([good, singular, good])
    with pytest.warns(NumericalWarning):
        L = psd_safe_cholesky(A)
    exact = torch.linalg.cholesky(good)
    assert torch.equal(L[0], exact) and torch.equal(L[2], exact)
    rebuilt = L[1] @ L[1].T
    assert torch.allclose(rebuilt, singular, atol=1e-6) and not torch.equal(rebuilt, singular)


def test_cholesky_gives_up_with_not_psd_error():
    A = -torch.eye(3, dtype=torch.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(NotPSDError):
            psd_safe_cholesky(A)
        with settings.cholesky_max_tries(0), pytest.raises(NotPSDError):
            psd_safe_cholesky(torch.ones(2, 2, dtype=torch.float64))
    with pytest.raises(NotPSDError, match="NaN"):
        psd_safe_cholesky(torch.full((2, 2), float("nan")))


@pytest.mark.parametrize("batch", BATCH_SHAPES)
@pytest.mark.parametrize("T,D,m", [(6, 2, 3), (2, 2, 7)])  # low rank (m < TD) and full rank
def test_log_prob_matches_numpy(batch, T, D, m):
    H, b, mu, Sigma, noise, y = _problem(batch, T, D, m)
    got = linear_gaussian_log_prob(y, H, b, mu, Sigma, noise)
    assert got.shape == batch
    flat = [t.reshape(-1, *t.shape[len(batch):]).numpy() for t in (y, H, b, mu, Sigma, noise)]
    want = np.array([_numpy_log_prob(*(f[i] for f in flat)) for i in range(flat[0].shape[0])]).reshape(batch)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-10, atol=1e-10)
    # the torch.distributions object agrees with the hand-written Woodbury path
    dist = marginal(H, b, mu, Sigma, noise)
    np.testing.assert_allclose(dist.log_prob(y.reshape(*batch, T * D)).numpy(), want, rtol=1e-9, atol=1e-9)


def test_log_prob_float32_and_cached_factor():
    H, b, mu, Sigma, noise, y = _problem((5,), 8, 2, 4)
    want = linear_gaussian_log_prob(y, H, b, mu, Sigma, noise)
    got = linear_gaussian_log_prob(*(t.float() for t in (y, H, b, mu, Sigma, noise)))
    assert got.dtype == torch.float32
    torch.testing.assert_close(got.double(), want, rtol=1e-4, atol=1e-3)
    cached = linear_gaussian_log_prob(y, H, b, mu, None, noise, scale_tril=torch.linalg.cholesky(Sigma))
    torch.testing.assert_close(cached, want)


def test_log_prob_broadcasts_models_against_batch():
    H, b, mu, Sigma, noise, _ = _problem((3,), 5, 2, 4)  # 3 models
    y = torch.randn(7, 1, 5, 2, dtype=torch.float64)  # 7 streams
    got = linear_gaussian_log_prob(y, H, b, mu, Sigma, noise)
    assert got.shape == (7, 3)
    for i in range(7):
        for j in range(3):
            one = linear_gaussian_log_prob(y[i, 0], H[j], b[j], mu[j], Sigma[j], noise[j])
            torch.testing.assert_close(got[i, j], one)


def test_mean_var_is_diagonal_of_moments():
    H, b, mu, Sigma, noise, _ = _problem((2,), 5, 3, 4)
    mean, cov = linear_gaussian_moments(H, b, mu, Sigma, noise)
    m2, var = linear_gaussian_mean_var(H, b, mu, Sigma, noise)
    torch.testing.assert_close(m2.reshape(2, -1), mean)
    torch.testing.assert_close(var.reshape(2, -1), cov.diagonal(dim1=-2, dim2=-1))


def test_log_prob_gradcheck():
    H, b, mu, Sigma, noise, y = _problem((2,), 3, 2, 2)
    A = torch.linalg.cholesky(Sigma).requires_grad_()
    inputs = (y.requires_grad_(), H.requires_grad_(), mu.requires_grad_(), A, noise.requires_grad_())

    def f(y, H, mu, A, noise):
        return linear_gaussian_log_prob(y, H, b, mu, A @ A.mT, noise)

    assert torch.autograd.gradcheck(f, inputs)
    # second order (what training through the unrolled filter needs), on the inputs training tunes
    assert torch.autograd.gradgradcheck(lambda y, noise: f(y, H, mu, A, noise), (inputs[0], inputs[4]))


def test_shape_errors_are_clear():
    H, b, mu, Sigma, noise, y = _problem((), 4, 2, 3)
    with pytest.raises(ValueError, match="do not match"):
        linear_gaussian_log_prob(y[:, :1], H, b, mu, Sigma, noise)
    with pytest.raises(ValueError, match="shapes do not fit"):
        linear_gaussian_log_prob(y, H, b, mu[:2], Sigma, noise)


def _kron_case(batch, T, D, K, dtype=torch.float64, seed=0):
    """A random Kronecker-basis problem (``H(s_t) = I_D (x) phi_t^T``, ``b = 0``) and its dense ``H``."""
    _, _, mu, Sigma, noise, y = _problem(batch, T, D, D * K, dtype, seed)
    phi, H = random_kron_basis(batch, T, D, K, dtype, seed + 1)
    return mu, Sigma, noise, y, phi, H


def _kron_log_prob(y, phi, mu, L, noise):
    from torchmotion.functional.conditioning_kron import kron_tables
    from torchmotion.functional.gaussian import kron_log_prob

    t = kron_tables(mu, None, noise, L)
    return kron_log_prob(y, phi, t.information, t.pick_information, noise.log().sum(-1))


@pytest.mark.parametrize("batch", BATCH_SHAPES)
@pytest.mark.parametrize("T,D,K", [(5, 2, 3), (4, 3, 2), (9, 1, 4)])  # T*D > m
def test_kron_log_prob_matches_numpy(batch, T, D, K):
    mu, Sigma, noise, y, phi, H = _kron_case(batch, T, D, K, seed=T + D + K)
    got = _kron_log_prob(y, phi, mu, torch.linalg.cholesky(Sigma), noise)
    flat = [a.reshape(-1, *a.shape[len(batch):]).numpy() for a in (y, H, torch.zeros_like(y), mu, Sigma, noise)]
    want = np.array([_numpy_log_prob(*(f[i] for f in flat)) for i in range(flat[0].shape[0])])
    np.testing.assert_allclose(got.reshape(-1).numpy(), want, rtol=1e-10, atol=1e-9)


def test_kron_log_prob_broadcasts_float32_and_gradcheck():
    mu, Sigma, noise, y, phi, H = _kron_case((4, 3), 6, 2, 2, seed=5)
    L = torch.linalg.cholesky(Sigma)
    # M = 3 models against (4, 3) phases and 4 observation sets (B, 1, T, D), as StackedModels.log_prob does
    got = _kron_log_prob(y[:, :1], phi, mu[0], L[0], noise[0])
    want = linear_gaussian_log_prob(y[:, :1], H, torch.zeros_like(y), mu[0], None, noise[0], scale_tril=L[0])
    torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-10)
    got32 = _kron_log_prob(*(t.float() for t in (y, phi, mu, L, noise)))
    assert got32.dtype == torch.float32
    torch.testing.assert_close(got32.double(), _kron_log_prob(y, phi, mu, L, noise), rtol=1e-4, atol=1e-3)
    inputs = tuple(t[0, 0].clone().requires_grad_() for t in (y, phi, mu, L, noise))
    assert torch.autograd.gradcheck(_kron_log_prob, inputs)


def test_kron_log_prob_shape_errors():
    mu, Sigma, noise, y, phi, _ = _kron_case((), 5, 2, 3)
    with pytest.raises(ValueError, match="do not fit"):
        _kron_log_prob(y[:4], phi, mu, torch.linalg.cholesky(Sigma), noise)
