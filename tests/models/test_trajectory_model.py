"""Properties every TrajectoryModel must have, checked on PPCA and ProMP alike."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.models._data import JOINTS2, synthetic_demos
from torchmotion.models import PPCA, ProMP

FACTORIES = {"ppca": lambda: PPCA(n_latent=3), "promp": lambda: ProMP(n_basis=8)}


@pytest.fixture(params=sorted(FACTORIES))
def model(request):
    Y, dur = synthetic_demos(n=14, N=30)
    return FACTORIES[request.param]().fit(Y, dur, JOINTS2, rate=100.0)


def _joint_gaussian_condition(model, s_obs, y_obs, s_query):
    """Brute force: marginal of (y_obs, f_query) from eq. 4, conditioned with the textbook formula."""
    s_all = torch.cat([s_obs, s_query])
    dist = model.marginal(s_all)
    mean = dist.mean.numpy()
    cov = dist.covariance_matrix.numpy()
    k = y_obs.numel()
    gain = cov[k:, :k] @ np.linalg.inv(cov[:k, :k])
    mean_c = mean[k:] + gain @ (y_obs.reshape(-1).numpy() - mean[:k])
    cov_c = cov[k:, k:] - gain @ cov[:k, k:]
    return mean_c, cov_c


def test_condition_once_equals_joint_gaussian(model):
    s_obs = torch.tensor([0.1, 0.25, 0.4], dtype=torch.float64)
    y_obs = model.mean(s_obs) + torch.tensor([[1.0, -2.0], [0.5, 0.3], [2.0, 1.0]], dtype=torch.float64)
    s_q = torch.tensor([0.6, 0.9], dtype=torch.float64)
    cond, nis = model.condition(s_obs, y_obs)
    want_mean, want_cov = _joint_gaussian_condition(model, s_obs, y_obs, s_q)
    got = cond.predict(s_q)
    np.testing.assert_allclose(got.mean.numpy(), want_mean, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(got.covariance_matrix.numpy(), want_cov, rtol=1e-6, atol=1e-7)
    assert nis.shape == () and float(nis) > 0


def test_condition_twice_equals_once_on_both(model):
    s = torch.tensor([0.05, 0.2, 0.35, 0.5], dtype=torch.float64)
    y = model.mean(s) + 0.7
    once, _ = model.condition(s, y)
    first, _ = model.condition(s[:2], y[:2])
    twice, _ = first.condition(s[2:], y[2:])
    torch.testing.assert_close(twice.prior_mean, once.prior_mean, rtol=1e-8, atol=1e-8)
    torch.testing.assert_close(twice.prior_covariance, once.prior_covariance, rtol=1e-7, atol=1e-9)
    assert torch.equal(model.prior_mean, model.with_prior(once.prior_mean, once.prior_covariance).prior_mean) is False


def test_conditioned_mean_passes_near_observations_as_noise_shrinks(model):
    s = torch.tensor([0.3], dtype=torch.float64)  # 2 values: PPCA with m = 3 can pass through them
    y = model.mean(s) + torch.tensor([[3.0, -3.0]], dtype=torch.float64)
    errors = []
    for scale in (1.0, 1e-2, 1e-5):
        model.noise_scale = torch.tensor(scale, dtype=torch.float64)
        cond, _ = model.condition(s, y)
        errors.append(float((cond.mean(s) - y).abs().max()))
    assert errors[0] > errors[1] > errors[2] and errors[2] < 1e-2


def test_partial_phase_query_is_a_partial_trajectory(model):
    full = torch.linspace(0, 1, 41, dtype=torch.float64)
    mean_full, var_full = model.predict_mean_var(full)
    mean_half, var_half = model.predict_mean_var(full[:21])  # phases 0..0.5
    torch.testing.assert_close(mean_half, mean_full[:21])
    torch.testing.assert_close(var_half, var_full[:21])
    assert not torch.allclose(mean_half, mean_full[::2])  # not the whole motion squeezed in


def test_predict_mean_var_is_the_marginal_diagonal(model):
    s = torch.linspace(0, 1, 7, dtype=torch.float64)
    dist = model.marginal(s)
    mean, var = model.predict_mean_var(s)
    torch.testing.assert_close(mean.reshape(-1), dist.mean)
    torch.testing.assert_close(var.reshape(-1), dist.covariance_matrix.diagonal())
    _, var_f = model.predict_mean_var(s, observation_noise=False)
    torch.testing.assert_close(var - var_f, model.observation_noise.expand(7, 2))


def test_log_prob_batch_consistency(model):
    g = torch.Generator().manual_seed(2)
    s = torch.rand(3, 6, generator=g, dtype=torch.float64)
    y = model.mean(s) + torch.randn(3, 6, 2, generator=g, dtype=torch.float64)
    batch = model.log_prob(y, s)
    assert batch.shape == (3,)
    for i in range(3):
        torch.testing.assert_close(batch[i], model.log_prob(y[i], s[i]))
        torch.testing.assert_close(model.log_prob(y[i : i + 1], s[i : i + 1])[0], batch[i])
    torch.testing.assert_close(batch.sum(), model.log_prob(y, s).sum())
    # batched conditioning equals conditioning each stream
    cond, nis = model.condition(s, y)
    for i in range(3):
        one, nis_i = model.condition(s[i], y[i])
        torch.testing.assert_close(cond.prior_mean[i], one.prior_mean)
        torch.testing.assert_close(nis[i], nis_i)


def test_mean_derivative_matches_finite_differences(model):
    s = torch.tensor([0.2, 0.45, 0.8], dtype=torch.float64)
    fd = (model.mean(s + 1e-6) - model.mean(s - 1e-6)) / 2e-6
    torch.testing.assert_close(model.mean_derivative(s), fd, rtol=1e-5, atol=1e-4)


def test_gradcheck_log_prob_and_condition(model):
    s = torch.tensor([0.15, 0.5, 0.65], dtype=torch.float64)
    y = (model.mean(s) + 0.3).requires_grad_()
    mu = model.prior_mean.clone().requires_grad_()

    def lp(y, mu):
        return model.with_prior(mu, model.prior_covariance).log_prob(y, s)

    def cond(y, mu):
        c, nis = model.with_prior(mu, model.prior_covariance).condition(s, y, process_noise=1e-3)
        return c.prior_mean, c.prior_covariance, nis

    assert torch.autograd.gradcheck(lp, (y, mu))
    assert torch.autograd.gradcheck(cond, (y, mu))
    sr = s.clone().requires_grad_()  # phases are differentiable too (the phase filter needs it)
    assert torch.autograd.gradcheck(lambda s_: model.log_prob(y.detach(), s_), (sr,))


@pytest.mark.parametrize("name", sorted(FACTORIES))
def test_float32_matches_float64(name):
    Y, dur = synthetic_demos(n=14, N=30)
    m64 = FACTORIES[name]().fit(Y, dur, JOINTS2, 100.0)
    m32 = FACTORIES[name]().fit(Y.float(), dur, JOINTS2, 100.0)
    s = torch.linspace(0, 1, 9)
    assert m32.mean(s).dtype == torch.float32
    torch.testing.assert_close(m32.mean(s).double(), m64.mean(s.double()), rtol=1e-4, atol=1e-3)
    y = Y[0, ::4][:8]
    s8 = torch.linspace(0, 1, 30, dtype=torch.float64)[::4][:8]
    lp32 = m32.log_prob(y.float(), s8.float())
    torch.testing.assert_close(lp32.double(), m64.log_prob(y, s8), rtol=1e-4, atol=1e-2)
    c32, _ = m32.condition(s8.float(), y.float())
    c64, _ = m64.condition(s8, y)
    torch.testing.assert_close(c32.mean(s).double(), c64.mean(s.double()), rtol=1e-3, atol=1e-2)


def test_phase_range_and_joint_errors(model):
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        model.mean(torch.tensor([0.5, 1.2], dtype=torch.float64))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        model.log_prob(torch.zeros(1, 2, dtype=torch.float64), torch.tensor([-0.1], dtype=torch.float64))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        model.mean(torch.tensor([float("nan")], dtype=torch.float64))
    # round-off beyond the end is clamped, not rejected
    torch.testing.assert_close(model.mean(torch.tensor([1.0 + 1e-9], dtype=torch.float64)),
                               model.mean(torch.tensor([1.0], dtype=torch.float64)))
    with pytest.raises(ValueError, match="hip_flexion_r"):
        model.log_prob(torch.zeros(4, 3, dtype=torch.float64), torch.linspace(0, 1, 4, dtype=torch.float64))
    with pytest.raises(ValueError, match="knee_angle_r"):
        model.condition(torch.tensor([0.5], dtype=torch.float64), torch.zeros(1, 1, dtype=torch.float64))
    with pytest.raises(ValueError, match="NaN"):
        model.condition(torch.tensor([0.5], dtype=torch.float64), torch.full((1, 2), float("nan"), dtype=torch.float64))
    with pytest.raises(RuntimeError, match="not fitted"):
        PPCA().mean(torch.tensor([0.5]))
