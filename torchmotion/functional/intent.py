"""Intent estimation: the log-posterior over the models of a database (paper III-D, eq. 7).

``log p(y_obs | a)`` is the log-density of eq. 4 of model ``a`` (unconditioned) at the phases
``s_n = v_a t_n / T_a`` of at most ``l = 30`` observations spread evenly over the observed interval; the
posterior is ``log p(a | y) = log p(y | a) + log p(a) - logsumexp_a(...)``. Streams in a batch see different
numbers of observations, so the density is computed with a mask by the Woodbury identity
(``R = diag(noise)``, ``Sigma_x = L L^T``, ``W = H L``):

.. math::

    \\log p(y) = -\\tfrac12\\big[r^T R^{-1} r - u^T C^{-1} u + \\log|C| + \\textstyle\\sum_{obs} \\log R
    + n D \\log 2\\pi\\big],\\quad C = I + W^T R^{-1} W,\\; u = W^T R^{-1} r,

where masked samples contribute nothing (their ``R^{-1}`` is zero): that is exactly the marginal of the
unmasked samples.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from torchmotion.functional._constants import eye as _eye
from torchmotion.functional.gaussian import psd_safe_cholesky

__all__ = ["evenly_spread", "masked_linear_gaussian_log_prob", "masked_residual_log_prob", "factor_log_prob",
           "ldl_pivots", "intent_log_posterior"]


def evenly_spread(first: Tensor, last: Tensor, n_max: int) -> tuple[Tensor, Tensor]:
    """At most ``n_max`` integer indices spread evenly over ``[first, last]`` (both ends included).

    With fewer than ``n_max`` samples in the interval every sample is taken once (and the rest masked).

    Returns:
        ``(index, mask)``; masked entries repeat ``last``.

    Shape:
        first, last: (*B,) long -> index (*B, n_max) long, mask (*B, n_max) bool.
    """
    span = (last - first).clamp_min(0)
    n = (span + 1).clamp_max(n_max)
    k = torch.arange(n_max, device=first.device)
    denom = (n - 1).clamp_min(1).unsqueeze(-1)
    offset = torch.round(k * span.unsqueeze(-1).double() / denom).long()
    mask = k < n.unsqueeze(-1)
    index = torch.where(mask, first.unsqueeze(-1) + offset, last.unsqueeze(-1))
    return index, mask


def masked_linear_gaussian_log_prob(
    y: Tensor, mask: Tensor, H: Tensor, b: Tensor, mu: Tensor, scale_tril: Tensor, noise: Tensor
) -> Tensor:
    """Log-density of eq. 4 at the unmasked samples only.

    Args:
        y: observations. mask: True for samples that count.
        H, b: basis and offset at their phases. mu: latent mean. scale_tril: Cholesky factor of ``Sigma_x``.
        noise: observation-noise variances per joint.

    Returns:
        ``log p(y[mask])`` per batch element.

    Shape:
        y: (*B, T, D); mask: (*B, T); H: (*B, T, D, m); b: (*B, T, D); mu: (*B, m); scale_tril: (*B, m, m);
        noise: (*B, D) -> (*B,).
    """
    r = y - b - (H @ mu[..., None, :, None]).squeeze(-1)
    W = H @ scale_tril.unsqueeze(-3)
    return masked_residual_log_prob(r, mask, W, noise)


def masked_residual_log_prob(r: Tensor, mask: Tensor, W: Tensor, noise: Tensor,
                             noise_terms: tuple[Tensor, Tensor] | None = None) -> Tensor:
    """:func:`masked_linear_gaussian_log_prob` from the residuals ``r = y - H mu - b`` and factors ``W = H L``.

    (The predictor interpolates ``H mu + b`` and ``H L`` from tables, saving two matrix products per call.)

    Args:
        mask: bool, or 0/1 of any dtype (only its float value is used).
        noise_terms: optional precomputed ``(1 / noise, sum(log noise) + D log 2 pi)`` (hot paths).

    Shape:
        r: (*B, T, D); mask: (*B, T); W: (*B, T, D, m); noise: (*B, D) -> (*B,).
    """
    D = r.shape[-1]
    if noise_terms is None:
        noise_terms = noise.reciprocal(), noise.log().sum(-1) + D * math.log(2.0 * math.pi)
    noise_inv, log_norm = noise_terms
    maskf = mask.to(r.dtype)
    scale = (noise_inv.sqrt().unsqueeze(-2) * maskf.unsqueeze(-1)).unsqueeze(-1)  # (*B, T, D, 1), 0 where masked
    shape = torch.broadcast_shapes(W.shape[:-1], r.shape)
    A = torch.cat([W.expand(*shape, W.shape[-1]), r.expand(shape).unsqueeze(-1)], -1) * scale
    return factor_log_prob(A, maskf.sum(-1), log_norm)


def factor_log_prob(A: Tensor, n_obs: Tensor, log_norm: Tensor) -> Tensor:
    """:func:`masked_residual_log_prob` from the noise-whitened factor ``A = R^-1/2 [W | r]``, whose rows at
    masked samples are zero (they then contribute nothing), and the number of kept samples.

    One Cholesky factor of the Gram matrix of ``A`` plus ``I`` (as in conditioning's information form):
    ``[[C, u], [u^T, r^T R^-1 r + 1]] = Lg Lg^T`` gives ``Lc`` and the last pivot ``l^2 = r^T R^-1 r - |Lc^-1 u|^2
    + 1``, so ``log p = -(l^2 - 1 + log|C| + n_obs log_norm) / 2``. Only the pivots (the squared diagonal of
    ``Lg``) are needed: a batch of 64 or more takes them from :func:`ldl_pivots` (the same factorisation without
    square roots, as accurate: float32 against float64, both within 1e-4 of ``log|C| + l^2`` on 1,000 paper-like
    streams, the two apart by as much), fewer by one LAPACK call.

    Args:
        A: ``R^-1/2 [W | r]`` per sample and joint, zero rows where masked.
        n_obs: kept samples. log_norm: ``sum(log noise) + D log 2 pi``.

    Shape:
        A: (*B, T, D, m + 1); n_obs, log_norm: broadcastable to (*B,) -> (*B,).
    """
    m = A.shape[-1] - 1
    lead, n = A.shape[:-3], A.shape[-3] * A.shape[-2]
    A = A.reshape(-1, n, m + 1)  # (prod B, T*D, m + 1): bmm, not the broadcasting matmul (fewer ops)
    if A.shape[0] >= 64:  # many: + I in place on the fresh product (bmm's backward does not need its output), the
        # same sums as baddbmm with I (which took twice bmm's time for 1,000 streams); the pivots by elimination
        G = torch.bmm(A.mT, A)
        G.diagonal(dim1=-2, dim2=-1).add_(1.0)
        pivots = ldl_pivots(G).reshape(*lead, m + 1)
        # -(l^2 + log|C| + n_obs log_norm - 1) / 2, l^2 the last pivot, log|C| the sum of the others' logs
        quad = torch.add(n_obs * log_norm, pivots[..., m])
        return torch.add(quad, pivots[..., :m].log().sum(-1)).sub_(1.0).mul_(-0.5)
    G = torch.baddbmm(_eye(m + 1, A.dtype, A.device), A.mT, A)  # few: one op
    diag = psd_safe_cholesky(G).diagonal(dim1=-2, dim2=-1).reshape(*lead, m + 1)
    last = diag[..., m]
    # -(l^2 + 2 sum log diag(Lc) + n_obs log_norm - 1) / 2, in fewer ops
    quad = torch.addcmul(n_obs * log_norm, last, last)
    return torch.add(quad, diag[..., :m].log().sum(-1), alpha=2.0).sub_(1.0).mul_(-0.5)


def ldl_pivots(G: Tensor) -> Tensor:
    """The pivots ``d`` of ``G = L diag(d) L^T`` (``L`` unit lower triangular): the squared diagonal of the
    Cholesky factor, for a batch of symmetric positive definite matrices, without pivoting or square roots.

    Gaussian elimination column by column on the batch-last layout ``(n, n, N)``: every entry is one contiguous
    N-vector, so each column is three elementwise ops on the whole batch (LAPACK's batched Cholesky of N = 1,320
    6 x 6 matrices took 1.6x as long, more inside the step). Meant for matrices whose pivots stay away from zero, such
    as ``I + A^T A`` (every pivot >= 1). In place on its own copy when no gradient is needed, else out of place:
    the same operations, so the same numbers.

    Shape:
        G: (N, n, n) -> (N, n).
    """
    S = G.permute(1, 2, 0).contiguous()  # (n, n, N)
    n = S.shape[0]
    pivots = []
    for j in range(n - 1):
        d, col = S[0, 0], S[1:, 0]
        pivots.append(d)
        update = col.unsqueeze(1) * (col / d).unsqueeze(0)  # the Schur complement's rank-one term
        if S.requires_grad:
            S = S[1:, 1:] - update
        else:
            S = S[1:, 1:].sub_(update)
    pivots.append(S[0, 0])
    return torch.stack(pivots, -1)


def intent_log_posterior(log_likelihood: Tensor, log_prior: Tensor) -> Tensor:
    """``log p(a | y)`` from ``log p(y | a)`` and ``log p(a)`` by ``logsumexp`` over the models.

    Shape:
        log_likelihood: (*B, M); log_prior: (M,) -> (*B, M).

    >>> lp = intent_log_posterior(torch.tensor([[-10.0, -12.0]]), torch.log(torch.tensor([0.5, 0.5])))
    >>> round(float(lp.exp()[0, 0]), 4)
    0.8808
    """
    joint = log_likelihood + log_prior
    return joint - torch.logsumexp(joint, dim=-1, keepdim=True)
