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


def _aligned_paper_like(seeds, N=100):
    import numpy as np

    from torchmotion.datasets import PAPER_LIKE_JOINTS, paper_like

    grid = np.linspace(0, 1, N)
    rows = []
    for seed in seeds:
        for d in paper_like(seed=seed, joints=PAPER_LIKE_JOINTS).demonstrations(label="squat"):
            rows.append(np.stack([np.interp(grid, d.phase.double().numpy(), d.values[:, j].double().numpy())
                                  for j in range(d.values.shape[1])], -1))
    return torch.tensor(np.stack(rows)).reshape(len(rows), -1)


def _assert_same_ppca(got, want, rtol):
    (W, b, s2), (W0, b0, s20) = got, want
    scale = float((W0 @ W0.mT).abs().max())
    torch.testing.assert_close(W @ W.mT, W0 @ W0.mT, rtol=0, atol=rtol * scale)  # W is identified up to signs
    torch.testing.assert_close(b, b0, rtol=0, atol=0)
    torch.testing.assert_close(s2, s20, rtol=rtol, atol=0)


def test_truncated_closed_form_equals_the_svd_on_paper_like():
    """Four paper_like seeds, 3 joints, 100 samples: 376 squats x 300 values takes the subspace iteration."""
    from torchmotion.models import ppca

    Y = _aligned_paper_like(range(4))
    assert min(Y.shape) >= ppca.EXACT_MAX_SIZE
    assert ppca._top_eigenpairs_subspace(Y - Y.mean(0), 5, 13) is not None  # the fast path converged
    _assert_same_ppca(ppca.ppca_closed_form(Y, 5), ppca.ppca_closed_form(Y, 5, method="exact"), rtol=1e-8)


def test_truncated_closed_form_equals_the_svd_on_random_data():
    """Smooth modes with gaps plus white noise (converges), and pure noise (no gap: the Gram fallback), on both
    sides (more demonstrations than values and fewer)."""
    from torchmotion.models import ppca

    for n, N, D in ((400, 60, 5), (250, 100, 4)):
        Y, _ = synthetic_demos(n=n, N=N, D=D, seed=n)
        Y = Y.reshape(n, -1)
        _assert_same_ppca(ppca.ppca_closed_form(Y, 3), ppca.ppca_closed_form(Y, 3, method="exact"), rtol=1e-8)
    noise = torch.randn(300, 240, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert ppca._top_eigenpairs_subspace(noise - noise.mean(0), 5, 13) is None
    _assert_same_ppca(ppca.ppca_closed_form(noise, 5), ppca.ppca_closed_form(noise, 5, method="exact"), rtol=1e-8)
    wide = noise.mT.contiguous()[:, :260]  # (240, 260): the Gram side switches
    _assert_same_ppca(ppca.ppca_closed_form(wide, 5), ppca.ppca_closed_form(wide, 5, method="exact"), rtol=1e-8)


def test_truncated_closed_form_float32_and_gradients():
    from torchmotion.models import ppca

    Y, _ = synthetic_demos(n=400, N=60, D=5, seed=1)
    Y = Y.reshape(400, -1)
    W, b, s2 = ppca.ppca_closed_form(Y.float(), 3)
    assert W.dtype == b.dtype == s2.dtype == torch.float32
    W0, b0, s20 = ppca.ppca_closed_form(Y, 3, method="exact")
    scale = float((W0 @ W0.mT).abs().max())
    torch.testing.assert_close((W @ W.mT).double(), W0 @ W0.mT, rtol=0, atol=1e-4 * scale)
    torch.testing.assert_close(s2.double(), s20, rtol=1e-3, atol=0)
    # a Y that takes gradients goes through the differentiable SVD, as before
    Yg = Y.clone().requires_grad_(True)
    Wg, _, s2g = ppca.ppca_closed_form(Yg, 3)
    (Wg.square().sum() + s2g).backward()
    assert Yg.grad is not None and bool(torch.isfinite(Yg.grad).all())


def test_truncated_closed_form_keeps_the_degenerate_data_error():
    from torchmotion.models import ppca

    g = torch.Generator().manual_seed(0)
    Y = torch.randn(300, 2, generator=g, dtype=torch.float64) @ torch.randn(2, 400, generator=g, dtype=torch.float64)
    with pytest.raises(ValueError, match="span fewer than 6 directions"):
        ppca.ppca_closed_form(Y, 5)
