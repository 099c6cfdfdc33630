"""Kalman conditioning against brute-force conditioning of the joint Gaussian of (x, y) in NumPy float64."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.models._data import one_thread  # noqa: F401  (autouse: single-threaded LAPACK)
from torchmotion.functional import condition

BATCH_SHAPES = [(), (4,), (3, 2)]


def _problem(batch, T, D, m, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    H = torch.randn(*batch, T, D, m, generator=g, dtype=dtype)
    b = torch.randn(*batch, T, D, generator=g, dtype=dtype)
    mu = torch.randn(*batch, m, generator=g, dtype=dtype)
    A = torch.randn(*batch, m, m, generator=g, dtype=dtype)
    Sigma = A @ A.mT / m + 0.1 * torch.eye(m, dtype=dtype)
    noise = torch.rand(*batch, D, generator=g, dtype=dtype) + 0.2
    y = torch.randn(*batch, T, D, generator=g, dtype=dtype)
    return mu, Sigma, H, b, noise, y


def _joint_condition(mu, Sigma, H, b, noise, y):
    """Brute force: the joint Gaussian of (x, vec y), then the textbook conditional x | y."""
    T, D, m = H.shape
    Hf = H.reshape(T * D, m)
    R = np.diag(np.tile(noise, T))
    Syy = Hf @ Sigma @ Hf.T + R
    Sxy = Sigma @ Hf.T
    r = y.reshape(-1) - Hf @ mu - b.reshape(-1)
    mu_c = mu + Sxy @ np.linalg.solve(Syy, r)
    Sigma_c = Sigma - Sxy @ np.linalg.solve(Syy, Sxy.T)
    return mu_c, Sigma_c, r @ np.linalg.solve(Syy, r)


@pytest.mark.parametrize("batch", BATCH_SHAPES)
def test_condition_once_equals_joint_gaussian(batch):
    args = _problem(batch, 4, 2, 5)
    mu_c, Sigma_c, nis = condition(*args)
    flat = [a.reshape(-1, *a.shape[len(batch):]).numpy() for a in args]
    for i in range(flat[0].shape[0]):
        want = _joint_condition(*(f[i] for f in flat))
        got = (mu_c.reshape(-1, 5)[i], Sigma_c.reshape(-1, 5, 5)[i], nis.reshape(-1)[i])
        for g_, w_ in zip(got, want):
            np.testing.assert_allclose(g_.numpy(), w_, rtol=1e-9, atol=1e-10)


def test_condition_twice_equals_once_on_both():
    mu, Sigma, H, b, noise, y = _problem((3,), 6, 2, 4)
    m1, S1, _ = condition(mu, Sigma, H[:, :2], b[:, :2], noise, y[:, :2])
    m2, S2, _ = condition(m1, S1, H[:, 2:], b[:, 2:], noise, y[:, 2:])
    m12, S12, _ = condition(mu, Sigma, H, b, noise, y)
    torch.testing.assert_close(m2, m12)
    torch.testing.assert_close(S2, S12)


def test_process_noise_is_a_predict_step():
    mu, Sigma, H, b, noise, y = _problem((2,), 3, 2, 4)
    q = torch.tensor([0.01, 0.3], dtype=torch.float64)
    got = condition(mu, Sigma, H, b, noise, y, process_noise=q)
    want = condition(mu, Sigma + q[:, None, None] * torch.eye(4, dtype=torch.float64), H, b, noise, y)
    for g_, w_ in zip(got, want):
        torch.testing.assert_close(g_, w_)


def test_nis_is_chi_square_when_consistent():
    g = torch.Generator().manual_seed(1)
    mu, Sigma, H, b, noise, _ = _problem((4000,), 3, 2, 4)
    x = mu + (torch.linalg.cholesky(Sigma) @ torch.randn(4000, 4, 1, generator=g, dtype=torch.float64)).squeeze(-1)
    y = (H @ x[:, None, :, None]).squeeze(-1) + b + noise.sqrt()[:, None] * torch.randn(4000, 3, 2, generator=g,
                                                                                      dtype=torch.float64)
    _, _, nis = condition(mu, Sigma, H, b, noise, y)
    assert abs(float(nis.mean()) - 6.0) < 0.25  # E[chi2_6] = 6, std of the mean ~ 0.055


def test_conditioned_mean_passes_through_observations_as_noise_shrinks():
    mu, Sigma, H, b, noise, y = _problem((), 2, 2, 6)  # 4 observations, 6 latents: interpolation possible
    errors = []
    for scale in (1e-1, 1e-3, 1e-5):
        m_c, _, _ = condition(mu, Sigma, H, b, noise * scale, y)
        errors.append(float(((H @ m_c[:, None]).squeeze(-1) + b - y).abs().max()))
    assert errors[0] > errors[1] > errors[2] and errors[2] < 1e-3


def test_joseph_form_stays_psd_in_float32():
    mu, Sigma, H, b, noise, y = _problem((8,), 10, 2, 5, dtype=torch.float32)
    m_c, S_c, nis = condition(mu, Sigma, H, b, noise * 1e-4, y)
    assert m_c.dtype == torch.float32
    assert torch.allclose(S_c, S_c.mT)
    assert bool((torch.linalg.eigvalsh(S_c.double()) > -1e-5).all())


def test_condition_gradcheck():
    mu, Sigma, H, b, noise, y = _problem((2,), 2, 2, 3)
    A = torch.linalg.cholesky(Sigma)
    inputs = tuple(t.clone().requires_grad_() for t in (mu, A, H, noise, y))

    def f(mu, A, H, noise, y):
        return condition(mu, A @ A.mT, H, b, noise, y, process_noise=0.01)

    assert torch.autograd.gradcheck(f, inputs)
    assert torch.autograd.gradgradcheck(lambda noise, y: f(inputs[0], inputs[1], inputs[2], noise, y)[0],
                                        (inputs[3], inputs[4]))


def test_condition_shape_errors():
    mu, Sigma, H, b, noise, y = _problem((), 3, 2, 4)
    with pytest.raises(ValueError, match="shapes do not fit"):
        condition(mu, Sigma, H, b, noise, y[:, :1])
    with pytest.raises(ValueError, match="do not fit"):
        condition(mu, Sigma, H, b, noise[:1], y)
