"""Intent: masked Woodbury log-density against a dense MultivariateNormal, posterior, even spreading."""

from __future__ import annotations

import pytest
import torch
from torch.distributions import MultivariateNormal

from torchmotion.functional.gaussian import linear_gaussian_log_prob
from torchmotion.functional.intent import (
    evenly_spread,
    intent_log_posterior,
    ldl_pivots,
    masked_linear_gaussian_log_prob,
)


@pytest.mark.parametrize("batch", [(), (3,), (2, 2), (70,)])  # 70: the pivots by ldl_pivots
def test_masked_log_prob_equals_dense_marginal_of_kept_samples(batch):
    g = torch.Generator().manual_seed(0)
    T, D, m = 6, 2, 3
    H = torch.randn(*batch, T, D, m, generator=g, dtype=torch.float64)
    b = torch.randn(*batch, T, D, generator=g, dtype=torch.float64)
    A = torch.randn(*batch, m, m, generator=g, dtype=torch.float64)
    Sigma = A @ A.mT + torch.eye(m, dtype=torch.float64)
    mu = torch.randn(*batch, m, generator=g, dtype=torch.float64)
    noise = torch.rand(*batch, D, generator=g, dtype=torch.float64) + 0.5
    y = torch.randn(*batch, T, D, generator=g, dtype=torch.float64)
    mask = torch.rand(*batch, T, generator=g) > 0.4
    mask[..., 0] = True
    lp = masked_linear_gaussian_log_prob(y, mask, H, b, mu, torch.linalg.cholesky(Sigma), noise)
    flat_y, flat_H, flat_b = y.reshape(-1, T, D), H.reshape(-1, T, D, m), b.reshape(-1, T, D)
    flat = [x.reshape(-1, *x.shape[len(batch):]) for x in (mu, Sigma, noise, mask)]
    for i, lpi in enumerate(lp.reshape(-1)):
        keep = flat[3][i]
        Hk = flat_H[i][keep].reshape(-1, m)
        cov = Hk @ flat[1][i] @ Hk.T + torch.diag(flat[2][i].repeat(int(keep.sum())))
        ref = MultivariateNormal(Hk @ flat[0][i] + flat_b[i][keep].reshape(-1), cov).log_prob(flat_y[i][keep].reshape(-1))
        torch.testing.assert_close(lpi, ref)
    full = masked_linear_gaussian_log_prob(y, torch.ones_like(mask), H, b, mu, torch.linalg.cholesky(Sigma), noise)
    torch.testing.assert_close(full, linear_gaussian_log_prob(y, H, b, mu, Sigma, noise))


def test_posterior_normalised_and_picks_the_generating_model():
    g = torch.Generator().manual_seed(1)
    T, D, m = 20, 2, 2
    s = torch.linspace(0, 1, T, dtype=torch.float64)
    H = torch.stack([torch.stack([torch.sin(3.14 * s), s], -1), torch.stack([s**2, torch.cos(3.14 * s)], -1)], -2)
    H = torch.stack([H * 30, H.flip(-1) * 30])  # two models (M, T, D, m), clearly different
    mu = torch.tensor([[1.0, 0.2], [1.0, 0.2]], dtype=torch.float64)
    L = torch.eye(m, dtype=torch.float64).expand(2, m, m) * 0.1
    noise = torch.ones(2, D, dtype=torch.float64)
    y = (H[1] @ mu[1]) + torch.randn(T, D, generator=g, dtype=torch.float64)
    ll = masked_linear_gaussian_log_prob(y, torch.ones(T, dtype=torch.bool), H, torch.zeros(2, T, D, dtype=torch.float64),
                                         mu, L, noise)
    lp = intent_log_posterior(ll, torch.log(torch.tensor([0.5, 0.5], dtype=torch.float64)))
    torch.testing.assert_close(lp.exp().sum(), torch.tensor(1.0, dtype=torch.float64))
    assert int(lp.argmax()) == 1 and float(lp[1].exp()) > 0.99


def test_evenly_spread():
    idx, mask = evenly_spread(torch.tensor([10, 0, 5]), torch.tensor([109, 3, 5]), 30)
    assert idx.shape == (3, 30)
    assert idx[0, 0] == 10 and idx[0, 29] == 109 and mask[0].all()
    assert torch.all(idx[0, 1:] > idx[0, :-1])
    assert mask[1].sum() == 4 and idx[1, :4].tolist() == [0, 1, 2, 3]
    assert mask[2].sum() == 1 and idx[2, 0] == 5


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_ldl_pivots_are_the_squared_cholesky_diagonal_with_its_gradient(dtype):
    """The pivots of G = L diag(d) L^T are diag(chol(G))^2 (float64 to 1e-12, float32 to float32 round-off), with
    and without a gradient the same numbers, and their gradient that of the Cholesky route."""
    g = torch.Generator().manual_seed(3)
    A = torch.randn(80, 40, 6, generator=g, dtype=torch.float64)
    G = (A.mT @ A + torch.eye(6, dtype=torch.float64)).to(dtype)
    ref = torch.linalg.cholesky(G.double()).diagonal(dim1=-2, dim2=-1) ** 2
    tol = dict(rtol=1e-12, atol=0) if dtype == torch.float64 else dict(rtol=2e-5, atol=0)
    d = ldl_pivots(G)
    assert d.shape == (80, 6) and d.dtype == dtype
    torch.testing.assert_close(d.double(), ref, **tol)
    Gg = G.clone().requires_grad_()
    dg = ldl_pivots(Gg)
    assert torch.equal(dg.detach(), d)  # out of place under autograd: the same operations
    w = torch.randn(80, 6, generator=g, dtype=dtype)
    (grad,) = torch.autograd.grad((dg.log() * w).sum(), Gg)
    Gc = G.clone().requires_grad_()
    (grad_ref,) = torch.autograd.grad(((torch.linalg.cholesky(Gc).diagonal(dim1=-2, dim2=-1) ** 2).log() * w).sum(), Gc)
    # the Cholesky gradient is symmetrised: compare the symmetric parts
    sym = lambda x: (x + x.mT) / 2  # noqa: E731
    torch.testing.assert_close(sym(grad), sym(grad_ref), **(tol if dtype == torch.float64 else dict(rtol=1e-3, atol=1e-5)))
