"""The tuning objective against independent computations on an analytic toy database."""

from __future__ import annotations

import math

import pytest
import torch
from torch.distributions import MultivariateNormal

from tests.training.toy import ToyStacked, sample_motions
from torchmotion.training.objective import _crossings, _masked_log_prob, _spread_indices, run_episode
from torchmotion.training.pairs import PairDataset, collate_pairs
from torchmotion.training.parameters import NoiseParameters, NoiseValues


def _episode(toy, progress=(0.5,), n=3, rate=25.0, seed=0):
    g = torch.Generator().manual_seed(seed)
    demos = [(y, label, rate) for label in (0, 1) for y, _ in sample_motions(toy, label, n, rate, g)]
    data = PairDataset(demos, progress=progress)
    return collate_pairs([data[i] for i in range(len(data))])


def test_masked_log_prob_equals_dense_density_of_kept_samples():
    toy = ToyStacked()
    s = torch.rand(2, 5, dtype=torch.float64)  # (M, T)
    H, b = toy.basis(s)
    y = torch.randn(2, 5, 2, dtype=torch.float64) * 10
    keep = torch.tensor([[True, False, True, True, False], [True, True, True, True, True]])
    got = _masked_log_prob(y, H, b, toy.prior_mean, toy.prior_covariance, toy.noise_covariance, keep)
    for i in range(2):
        k = keep[i]
        Hk = H[i, k].reshape(-1, 8)
        cov = Hk @ toy.prior_covariance[i] @ Hk.T + torch.diag(toy.noise_covariance[i].repeat(int(k.sum())))
        want = MultivariateNormal(Hk @ toy.prior_mean[i] + b[i, k].reshape(-1), cov).log_prob(y[i, k].reshape(-1))
        assert torch.allclose(got[i], want, rtol=1e-10)


def test_spread_and_crossing_indices():
    mask = torch.tensor([[False, True, True, True, True, True, False], [True, True, False, False, False, False, False]])
    idx, keep = _spread_indices(mask, 3)
    assert idx[0].tolist() == [1, 3, 5] and keep[0].all()
    assert idx[1, :2].tolist() == [0, 1] and keep[1].tolist() == [True, True, False]
    s = torch.tensor([[[0.0, 0.04, 0.06, 0.09, 0.11, 0.5]]])
    cidx, ckeep = _crossings(s, torch.ones_like(s, dtype=torch.bool), 0.05, 4)
    assert cidx[0, 0, ckeep[0, 0]].tolist() == [2, 4, 5]


def test_nlpd_equals_batch_conditioning_and_dense_predictive():
    """Sequential 5 % updates with rho -> 0 equal one joint-Gaussian conditioning on the same samples."""
    toy = ToyStacked()
    ep = _episode(toy, progress=(0.6,), n=1)
    P = NoiseParameters(NoiseValues(rho_cond=1e-9))
    out = run_episode(toy, toy.log_prior, ep, P.q, P.p0, P.r_scale, P.rho_cond, P.obs_noise_scale)
    for bi in range(ep.y.shape[0]):
        terms = []
        for a in range(2):
            phase = (out.speed[bi, a] * ep.t[bi] / toy.duration[a]).clamp(0, 1).detach()
            level = torch.floor(phase / 0.05 + 1e-9)
            rows = [n for n in range(len(phase)) if ep.mask[bi, n] and level[n] > (level[n - 1] if n else 0)]
            H, b = toy.basis(phase[rows])
            Hf = H.reshape(-1, 8)
            mu0, S0 = toy.prior_mean[a], toy.prior_covariance[a]
            Sy = Hf @ S0 @ Hf.T + torch.diag(toy.noise_covariance[a].repeat(len(rows)))
            gain = torch.linalg.solve(Sy, Hf @ S0).T
            mu = mu0 + gain @ (ep.y[bi, rows].reshape(-1) - b.reshape(-1) - Hf @ mu0)
            S = S0 - gain @ Hf @ S0
            f = ep.future_mask[bi]
            sf = (out.speed[bi, a] * ep.t_future[bi, f] / toy.duration[a]).clamp(0, 1).detach()
            Hp, bp = toy.basis(sf)
            dist = MultivariateNormal(Hp @ mu + bp, Hp @ S @ Hp.mT + torch.diag(toy.noise_covariance[a]))
            terms.append(out.log_posterior[bi, a].detach() + dist.log_prob(ep.y_future[bi, f]).sum())
        want = -torch.logsumexp(torch.stack(terms), 0) / (int(ep.future_mask[bi].sum()) * 2)
        assert torch.allclose(out.nlpd[bi].detach(), want, rtol=1e-6), (bi, out.nlpd[bi], want)


def test_true_model_wins_and_gradients_reach_every_tuned_parameter():
    toy = ToyStacked()
    ep = _episode(toy, progress=(0.5, 0.8), n=2)
    P = NoiseParameters(tune=("q", "p0", "r_scale", "rho_cond", "obs_noise_scale"))
    out = run_episode(toy, toy.log_prior, ep, P.q, P.p0, P.r_scale, P.rho_cond, P.obs_noise_scale)
    assert out.correct.float().mean() >= 0.75
    # speeds recovered roughly (motions were played at 0.8-1.25x)
    true = out.speed.gather(-1, ep.label[:, None])[:, 0]
    assert ((true > 0.6) & (true < 1.5)).all(), true
    (out.nlpd.mean() + out.cross_entropy.mean()).backward()
    for name in P.tuned:
        grad = getattr(P, f"raw_{name}").grad
        assert grad is not None and torch.isfinite(grad) and grad != 0, name
    assert P.raw_gamma.grad is None


def test_float32_runs():
    toy = ToyStacked(dtype=torch.float32)
    ep = _episode(toy, progress=(0.5,), n=1)
    for f in ("y", "t", "y_future", "t_future"):
        setattr(ep, f, getattr(ep, f).float())
    P = NoiseParameters()
    out = run_episode(toy, toy.log_prior, ep, P.q, P.p0, P.r_scale, P.rho_cond, P.obs_noise_scale)
    assert out.nlpd.dtype == torch.float32 and torch.isfinite(out.nlpd).all()


def test_noise_values_reject_non_positive():
    with pytest.raises(ValueError, match="rho_cond"):
        NoiseValues(rho_cond=0.0)
    with pytest.raises(ValueError, match="unknown noise parameter"):
        NoiseParameters(tune=("Q",))
    assert math.isclose(float(NoiseParameters().rho_cond.detach().square()), 0.001)


def test_soft_dtw_onset_moves_with_gamma_and_recovers_a_clean_onset():
    """Motions preceded by rest: the soft onset lands near the label and gamma gets a gradient."""
    toy = ToyStacked()
    g = torch.Generator().manual_seed(3)
    rate = 25.0
    demos = []
    for label in (0, 1):
        for y, _ in sample_motions(toy, label, 2, rate, g):
            lead = y[:1].expand(20, -1) + 0.3 * torch.randn(20, 2, generator=g, dtype=y.dtype)
            demos.append((y, label, rate, lead))
    ep = collate_pairs([PairDataset(demos, progress=(0.6,))[i] for i in range(4)])
    assert ep.lead.shape == (4, 20, 2) and ep.lead_mask.all()
    P = NoiseParameters(NoiseValues(gamma=20.0), tune=("gamma", "rho_cond"))
    out = run_episode(toy, toy.log_prior, ep, P.q, P.p0, P.r_scale, P.rho_cond, P.obs_noise_scale,
                      gamma=P.gamma, rate=rate, window=20)
    true_shift = out.onset_shift.gather(-1, ep.label[:, None])[:, 0]
    assert (true_shift.abs() < 0.4).all(), true_shift  # within 10 samples at 25 Hz
    out.nlpd.mean().backward()
    assert torch.isfinite(P.raw_gamma.grad) and P.raw_gamma.grad != 0
