"""Random linear-Gaussian problems shared by the gaussian and conditioning tests."""

from __future__ import annotations

import torch

BATCH_SHAPES = [(), (4,), (3, 2)]


def random_problem(batch, T, D, m, dtype=torch.float64, seed=0, y_scale=1.0):
    """``(mu, Sigma, H, b, noise, y)`` of a random model ``y = H x + b + eps`` with a well-conditioned prior.

    Shape:
        mu (*batch, m); Sigma (*batch, m, m); H (*batch, T, D, m); b, y (*batch, T, D); noise (*batch, D).
    """
    g = torch.Generator().manual_seed(seed)
    H = torch.randn(*batch, T, D, m, generator=g, dtype=dtype)
    b = torch.randn(*batch, T, D, generator=g, dtype=dtype)
    mu = torch.randn(*batch, m, generator=g, dtype=dtype)
    A = torch.randn(*batch, m, m, generator=g, dtype=dtype)
    Sigma = A @ A.mT / m + 0.1 * torch.eye(m, dtype=dtype)
    noise = torch.rand(*batch, D, generator=g, dtype=dtype) + 0.2
    y = torch.randn(*batch, T, D, generator=g, dtype=dtype) * y_scale
    return mu, Sigma, H, b, noise, y


def random_kron_basis(batch, T, D, K, dtype=torch.float64, seed=0):
    """Random normalised basis values ``phi`` (*batch, T, K) and the dense ``H(s_t) = I_D (x) phi_t^T``
    (*batch, T, D, D*K) written out block by block (the independent reference of the Kronecker fast paths)."""
    g = torch.Generator().manual_seed(seed)
    phi = torch.rand(*batch, T, K, generator=g, dtype=dtype) + 0.1
    phi = phi / phi.sum(-1, keepdim=True)
    H = torch.zeros(*batch, T, D, D * K, dtype=dtype)
    for d in range(D):
        H[..., d, d * K:(d + 1) * K] = phi
    return phi, H


def assert_symmetric(S: torch.Tensor, ulps: float = 64.0) -> None:
    """``S`` equals ``S^T`` to round-off: ``|S - S^T| <= ulps * eps * max|S|``.

    Not bit for bit: a Gram product ``X^T X`` is symmetric in exact arithmetic, but a BLAS kernel may sum the
    ``(i, j)`` and ``(j, i)`` entries in different orders (it does on some CPUs), so only a tolerance holds on every
    machine. 64 ulps of the largest entry is far below any error that matters and far above such reordering.

    Shape: ``S`` (*B, m, m).
    """
    scale = float(S.detach().abs().amax()) if S.numel() else 0.0
    worst = float((S.detach() - S.detach().mT).abs().amax()) if S.numel() else 0.0
    bound = ulps * torch.finfo(S.dtype).eps * scale
    assert worst <= bound, f"not symmetric: max |S - S^T| = {worst:.3g} > {bound:.3g} ({ulps:g} ulps of max |S|)"
