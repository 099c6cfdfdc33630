"""Kalman conditioning against brute-force conditioning of the joint Gaussian of (x, y) in NumPy float64."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.functional.gaussian_problems import BATCH_SHAPES, assert_symmetric, random_kron_basis
from tests.functional.gaussian_problems import random_problem as _problem
from tests.models._data import one_thread  # noqa: F401  (autouse: single-threaded LAPACK)
from torchmotion.functional import condition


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
    assert_symmetric(S_c)
    assert bool((torch.linalg.eigvalsh(S_c.double()) > -1e-5).all())


def _check_condition_gradients(T, D, m, second_order_output):
    """gradcheck of every output, gradgradcheck of one, wrt (mu, chol(Sigma), H, noise, y), float64."""
    mu, Sigma, H, b, noise, y = _problem((2,), T, D, m)
    A = torch.linalg.cholesky(Sigma)
    inputs = tuple(t.clone().requires_grad_() for t in (mu, A, H, noise, y))

    def f(mu, A, H, noise, y):
        return condition(mu, A @ A.mT, H, b, noise, y, process_noise=0.01)

    assert torch.autograd.gradcheck(f, inputs)
    assert torch.autograd.gradgradcheck(
        lambda noise, y: f(inputs[0], inputs[1], inputs[2], noise, y)[second_order_output], (inputs[3], inputs[4]))


def test_condition_gradcheck():
    _check_condition_gradients(2, 2, 3, second_order_output=0)


def test_condition_shape_errors():
    mu, Sigma, H, b, noise, y = _problem((), 3, 2, 4)
    with pytest.raises(ValueError, match="shapes do not fit"):
        condition(mu, Sigma, H, b, noise, y[:, :1])
    with pytest.raises(ValueError, match="do not fit"):
        condition(mu, Sigma, H, b, noise[:1], y)


@pytest.mark.parametrize("T,D", [(1, 1), (1, 2), (1, 3), (2, 2), (5, 1)])
@pytest.mark.parametrize("m", [3, 6])
def test_sequential_and_joint_updates_equal_joint_gaussian(T, D, m):
    """Both update paths, forced, against brute force: mean, covariance and NIS, with process noise."""
    from torchmotion.functional.conditioning import _joint_update, _sequential_update

    mu, Sigma, H, b, noise, y = _problem((3,), T, D, m, seed=T * 10 + D + m)
    n = T * D
    q = 0.05
    P = Sigma + q * torch.eye(m, dtype=torch.float64)
    Hf = H.reshape(3, n, m)
    R = noise.repeat(1, T)
    nu = (y - b).reshape(3, n, 1) - Hf @ mu.unsqueeze(-1)
    seq = _sequential_update(mu, P, Hf, R, nu)
    joint = _joint_update(mu, P, Hf, R, nu)
    public = condition(mu, Sigma, H, b, noise, y, process_noise=q)
    for i in range(3):
        want = _joint_condition(mu[i].numpy(), P[i].numpy(), H[i].numpy(), b[i].numpy(), noise[i].numpy(),
                                y[i].numpy())
        for out in (seq, joint, public):
            for g_, w_ in zip((out[0][i], out[1][i], out[2][i]), want):
                np.testing.assert_allclose(g_.numpy(), w_, rtol=1e-9, atol=1e-10)
    assert_symmetric(seq[1])
    assert_symmetric(joint[1])


def test_single_observation_broadcasts_like_the_stacked_models():
    """(B, M) streams against M priors, one scalar (the online step's shapes): equals the per-item updates."""
    mu, Sigma, H, b, noise, y = _problem((4, 3), 1, 1, 5, seed=7)
    mu0, Sigma0, noise0 = mu[0], Sigma[0], noise[0]  # (M, ...) shared by the 4 streams
    m_c, S_c, nis = condition(mu0, Sigma0, H, b, noise0, y, process_noise=torch.tensor([0.01], dtype=torch.float64))
    assert m_c.shape == (4, 3, 5) and S_c.shape == (4, 3, 5, 5) and nis.shape == (4, 3)
    for i in range(4):
        for j in range(3):
            want = condition(mu0[j], Sigma0[j] + 0.01 * torch.eye(5, dtype=torch.float64), H[i, j], b[i, j],
                             noise0[j], y[i, j])
            for g_, w_ in zip((m_c[i, j], S_c[i, j], nis[i, j]), want):
                torch.testing.assert_close(g_, w_, rtol=1e-12, atol=1e-12)


def test_single_scalar_update_float32_and_gradcheck():
    mu, Sigma, H, b, noise, y = _problem((8,), 1, 1, 5, dtype=torch.float32)
    m_c, S_c, nis = condition(mu, Sigma, H, b, noise * 1e-4, y)
    assert m_c.dtype == S_c.dtype == nis.dtype == torch.float32
    want = condition(*(t.double() for t in (mu, Sigma, H, b, noise * 1e-4, y)))
    torch.testing.assert_close(m_c.double(), want[0], rtol=1e-3, atol=1e-3)
    assert_symmetric(S_c)
    assert bool((torch.linalg.eigvalsh(S_c.double()) > -1e-5).all())

    _check_condition_gradients(1, 1, 3, second_order_output=1)


def test_noise_with_extra_batch_dimensions_broadcasts():
    mu, Sigma, H, b, noise, y = _problem((), 3, 2, 4)
    noises = torch.stack([noise, 2 * noise])  # (2, D): batch only in the noise
    m_c, S_c, nis = condition(mu, Sigma, H, b, noises, y)
    for i in range(2):
        want = condition(mu, Sigma, H, b, noises[i], y)
        for g_, w_ in zip((m_c[i], S_c[i], nis[i]), want):
            torch.testing.assert_close(g_, w_)


@pytest.mark.parametrize("batch", BATCH_SHAPES)
def test_information_update_equals_joint_gaussian(batch):
    """The square-root information form (taken when T*D >= m) against brute force, forced and via condition."""
    from torchmotion.functional.conditioning import _information_update

    T, D, m = 5, 2, 4
    mu, Sigma, H, b, noise, y = _problem(batch, T, D, m, seed=3)
    Hf = H.reshape(*batch, T * D, m)
    R = noise.repeat(*([1] * len(batch)), T)
    nu = (y - b).reshape(*batch, T * D, 1) - Hf @ mu.unsqueeze(-1)
    forced = _information_update(mu, torch.linalg.cholesky(Sigma), Hf, R, nu)
    public = condition(mu, Sigma, H, b, noise, y)
    flat = [a.reshape(-1, *a.shape[len(batch):]).numpy() for a in (mu, Sigma, H, b, noise, y)]
    for i in range(flat[0].shape[0]):
        want = _joint_condition(*(f[i] for f in flat))
        for out in (forced, public):
            got = (out[0].reshape(-1, m)[i], out[1].reshape(-1, m, m)[i], out[2].reshape(-1)[i])
            for g_, w_ in zip(got, want):
                np.testing.assert_allclose(g_.numpy(), w_, rtol=1e-9, atol=1e-10)
    assert_symmetric(public[1])


def test_information_update_zero_innovation_and_shared_prior():
    """Observations exactly at the prior mean (NIS 0: the +1 pivot guard), M priors against (B, M) streams."""
    mu, Sigma, H, b, noise, _ = _problem((2, 3), 4, 2, 3, seed=5)
    y0 = (H @ mu[..., None, :, None]).squeeze(-1) + b
    _, S0, nis0 = condition(mu, Sigma, H, b, noise, y0)
    assert float(nis0.abs().max()) < 1e-12
    mu_c, S_c, nis = condition(mu[0], Sigma[0], H, b, noise[0], y0 + 0.3)
    for i in range(2):
        for j in range(3):
            want = _joint_condition(mu[0, j].numpy(), Sigma[0, j].numpy(), H[i, j].numpy(), b[i, j].numpy(),
                                    noise[0, j].numpy(), (y0 + 0.3)[i, j].numpy())
            for g_, w_ in zip((mu_c[i, j], S_c[i, j], nis[i, j]), want):
                np.testing.assert_allclose(g_.numpy(), w_, rtol=1e-9, atol=1e-10)


def test_singular_prior_falls_back_to_the_joint_update_without_jitter():
    import warnings

    mu, Sigma, H, b, noise, y = _problem((), 4, 2, 4, seed=9)
    v = torch.randn(4, 2, dtype=torch.float64)
    singular = v @ v.mT  # rank 2: no Cholesky factor, the information form cannot start
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m_c, S_c, nis = condition(mu, singular, H, b, noise, y)
    want = _joint_condition(mu.numpy(), singular.numpy(), H.numpy(), b.numpy(), noise.numpy(), y.numpy())
    for g_, w_ in zip((m_c, S_c, nis), want):
        np.testing.assert_allclose(g_.numpy(), w_, rtol=1e-8, atol=1e-9)


def test_cached_scale_tril_gives_the_same_update():
    mu, Sigma, H, b, noise, y = _problem((3,), 4, 2, 5, seed=11)  # T*D = 8 >= m: the information form
    L = torch.linalg.cholesky(Sigma)
    for q in (0.0, 0.02):  # with process noise the factor of Sigma is not used
        want = condition(mu, Sigma, H, b, noise, y, process_noise=q)
        got = condition(mu, Sigma, H, b, noise, y, process_noise=q, scale_tril=L)
        for g_, w_ in zip(got, want):
            torch.testing.assert_close(g_, w_, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("T,D,m", [(1, 2, 4), (3, 2, 4)])  # the joint update (T*D < m), the information form
def test_every_update_form_passes_gradcheck(T, D, m):
    mu, Sigma, H, b, noise, y = _problem((2,), T, D, m, seed=13)
    A = torch.linalg.cholesky(Sigma)
    inputs = tuple(t.clone().requires_grad_() for t in (mu, A, H, noise, y))

    def f(mu, A, H, noise, y):
        return condition(mu, A @ A.mT, H, b, noise, y, process_noise=0.01)

    assert torch.autograd.gradcheck(f, inputs)
    assert torch.autograd.gradgradcheck(lambda A, y: f(inputs[0], A, inputs[2], inputs[3], y)[1],
                                        (inputs[1], inputs[4]))


def _kron_problem(batch, T, D, K, dtype=torch.float64, seed=0):
    """A random problem whose basis is ``H(s_t) = I_D (x) phi_t^T``: ``(mu, Sigma, phi, noise, y)`` and the dense
    ``H`` written out block by block (the independent reference)."""
    mu, Sigma, _, _, noise, y = _problem(batch, T, D, D * K, dtype=dtype, seed=seed)
    phi, H = random_kron_basis(batch, T, D, K, dtype, seed + 100)
    return mu, Sigma, phi, noise, y, H


# (T, D, K): T*D < m (the joint form, one scalar, one time step, several), T*D >= m (the information form)
KRON_SIZES = [(1, 2, 4), (1, 1, 3), (4, 2, 5), (3, 2, 3), (2, 3, 2), (6, 2, 4)]


@pytest.mark.parametrize("T,D,K", KRON_SIZES)
@pytest.mark.parametrize("batch", BATCH_SHAPES)
def test_kron_conditioning_equals_joint_gaussian(batch, T, D, K):
    """condition_kron, with and without cached tables, against brute force on the dense H, with process noise."""
    from torchmotion.functional.conditioning_kron import condition_kron, kron_tables

    mu, Sigma, phi, noise, y, H = _kron_problem(batch, T, D, K, seed=T + 10 * D + 100 * K)
    m, q = D * K, 0.05
    P = Sigma + q * torch.eye(m, dtype=torch.float64)
    tables = kron_tables(mu, P, noise, torch.linalg.cholesky(P))
    outs = [condition_kron(mu, Sigma, phi, noise, y, process_noise=q),
            condition_kron(mu, P, phi, noise, y),
            condition_kron(mu, P, phi, noise, y, tables=tables),
            condition_kron(mu, Sigma, phi, noise, y, process_noise=q, tables=tables)]  # ignored: not P's
    flat = [a.reshape(-1, *a.shape[len(batch):]).numpy() for a in (mu, P, H, torch.zeros_like(y), noise, y)]
    for i in range(flat[0].shape[0]):
        want = _joint_condition(*(f[i] for f in flat))
        for out in outs:
            got = (out[0].reshape(-1, m)[i], out[1].reshape(-1, m, m)[i], out[2].reshape(-1)[i])
            for g_, w_ in zip(got, want):
                np.testing.assert_allclose(g_.numpy(), w_, rtol=1e-9, atol=1e-10)
    for out in outs:
        assert_symmetric(out[1])


def test_kron_conditioning_broadcasts_like_the_stacked_models():
    """M priors (and their cached tables) against (B, M) phases and (B, 1) observation sets."""
    from torchmotion.functional.conditioning_kron import condition_kron, kron_tables

    for T in (1, 5):  # the joint form and the information form (T*D = 10 >= m = 8)
        mu, Sigma, phi, noise, y, H = _kron_problem((4, 3), T, 2, 4, seed=T)
        mu0, Sigma0, noise0, y0 = mu[0], Sigma[0], noise[0], y[:, :1]
        tables = kron_tables(mu0, Sigma0, noise0, torch.linalg.cholesky(Sigma0))
        m_c, S_c, nis = condition_kron(mu0, Sigma0, phi, noise0, y0, tables=tables)
        assert m_c.shape == (4, 3, 8) and S_c.shape == (4, 3, 8, 8) and nis.shape == (4, 3)
        for i in range(4):
            for j in range(3):
                want = condition(mu0[j], Sigma0[j], H[i, j], torch.zeros_like(y[i, 0]), noise0[j], y[i, 0])
                for g_, w_ in zip((m_c[i, j], S_c[i, j], nis[i, j]), want):
                    torch.testing.assert_close(g_, w_, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("T", [1, 3])  # the joint form (T*D = 2 < m = 6), the information form (6 >= 6)
def test_kron_conditioning_gradcheck(T):
    from torchmotion.functional.conditioning_kron import condition_kron

    mu, Sigma, phi, noise, y, _ = _kron_problem((2,), T, 2, 3, seed=17)
    A = torch.linalg.cholesky(Sigma)
    inputs = tuple(t.clone().requires_grad_() for t in (mu, A, phi, noise, y))

    def f(mu, A, phi, noise, y):
        return condition_kron(mu, A @ A.mT, phi, noise, y, process_noise=0.01)

    assert torch.autograd.gradcheck(f, inputs)
    assert torch.autograd.gradgradcheck(lambda A, y: f(inputs[0], A, inputs[2], inputs[3], y)[1],
                                        (inputs[1], inputs[4]))


@pytest.mark.parametrize("T", [1, 6])
def test_kron_conditioning_float32(T):
    from torchmotion.functional.conditioning_kron import condition_kron

    args = _kron_problem((8,), T, 2, 3, dtype=torch.float32, seed=21)[:5]
    m_c, S_c, nis = condition_kron(*args)
    assert m_c.dtype == S_c.dtype == nis.dtype == torch.float32
    want = condition_kron(*(t.double() for t in args))
    for g_, w_ in zip((m_c, S_c, nis), want):
        torch.testing.assert_close(g_.double(), w_, rtol=1e-4, atol=1e-4)
    assert bool((torch.linalg.eigvalsh(S_c.double()) > -1e-5).all())


def test_kron_conditioning_singular_prior_and_bad_shapes():
    import warnings

    from torchmotion.functional.conditioning_kron import condition_kron

    mu, _, phi, noise, y, H = _kron_problem((), 3, 2, 2, seed=23)  # T*D = 6 >= m = 4: the information form...
    v = torch.randn(4, 2, dtype=torch.float64)
    singular = v @ v.mT  # ... cannot start without a factor: the joint form, no jitter
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = condition_kron(mu, singular, phi, noise, y)
    want = _joint_condition(mu.numpy(), singular.numpy(), H.numpy(), np.zeros((3, 2)), noise.numpy(), y.numpy())
    for g_, w_ in zip(got, want):
        np.testing.assert_allclose(g_.numpy(), w_, rtol=1e-8, atol=1e-9)
    with pytest.raises(ValueError, match="shapes do not fit"):
        condition_kron(mu, singular, phi, noise, y[:2])
    with pytest.raises(ValueError, match="shapes do not fit"):
        condition_kron(mu[:3], singular, phi, noise, y)


def test_joint_square_root_update_float32_with_precise_observations():
    """The joint form (T*D < m) in float32 with observations 1e4 x more precise than before: symmetric, PSD to
    round-off, and the float64 posterior to float32 accuracy."""
    mu, Sigma, H, b, noise, y = _problem((16,), 1, 2, 5, dtype=torch.float32, seed=25)
    m_c, S_c, nis = condition(mu, Sigma, H, b, noise * 1e-4, y)
    want = condition(*(t.double() for t in (mu, Sigma, H, b, noise * 1e-4, y)))
    assert_symmetric(S_c)
    assert bool((torch.linalg.eigvalsh(S_c.double()) > -1e-5).all())
    for g_, w_ in zip((m_c, S_c, nis), want):
        torch.testing.assert_close(g_.double(), w_, rtol=1e-4, atol=1e-4)


def test_cached_constants_made_under_inference_mode_serve_autograd():
    """The cached eye / unit vector are made outside inference mode even when first asked for inside it."""
    from torchmotion.functional import _constants
    from torchmotion.functional.conditioning_kron import condition_kron

    _constants._CACHE.clear()
    mu, Sigma, H, b, noise, y = _problem((2,), 1, 2, 6, seed=29)
    kron = _kron_problem((2,), 1, 2, 3, seed=29)[:5]
    with torch.inference_mode():
        condition(mu, Sigma, H, b, noise, y, process_noise=0.1)
        condition_kron(*kron, process_noise=0.1)
    q = torch.tensor([0.1, 0.2], dtype=torch.float64, requires_grad=True)
    for out in (condition(mu, Sigma, H, b, noise, y, process_noise=q), condition_kron(*kron, process_noise=q)):
        (grad,) = torch.autograd.grad(out[1].sum() + out[0].sum(), q)
        assert grad.shape == (2,) and bool(torch.isfinite(grad).all()) and bool((grad != 0).all())
