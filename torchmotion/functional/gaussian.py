"""Gaussian building blocks: a PSD-safe Cholesky and the linear-Gaussian marginal of DESIGN.md eq. 4.

A trajectory model ``f(s) = H(s) x + b(s) + eps`` with ``x ~ N(mu, Sigma)`` and ``eps ~ N(0, diag(noise))`` has,
at ``T`` phases, the marginal

.. math::

    \\operatorname{vec}(Y) \\sim \\mathcal{N}(H \\mu + b,\\; H \\Sigma H^\\top + I_T \\otimes \\operatorname{diag}(r)).

Flattened trajectories are time-major: element ``t * D + d`` is joint ``d`` at phase ``t`` (``Y.reshape(*B, T * D)``).

The log-density uses the Woodbury identity with ``W = H L`` (``L L^T = Sigma``): only an ``m x m`` matrix is
factored, ``C = I + W^T R^{-1} W``. It is hand-written rather than built on
``torch.distributions.LowRankMultivariateNormal`` because the online filter evaluates it at 100 Hz for every
model: constructing a distribution object per call costs more than the maths, and the caller can pass a cached
``scale_tril`` of ``Sigma`` so no factorisation of the prior is repeated. :func:`marginal` still returns the
``torch.distributions`` object for users who want sampling and entropy; tests check the two agree.
"""

from __future__ import annotations

import math
import warnings

import torch
from torch.distributions import LowRankMultivariateNormal, MultivariateNormal

from torchmotion import settings

__all__ = [
    "NumericalWarning",
    "NotPSDError",
    "psd_safe_cholesky",
    "linear_gaussian_moments",
    "linear_gaussian_mean_var",
    "linear_gaussian_log_prob",
    "kron_log_prob",
    "marginal",
]


class NumericalWarning(RuntimeWarning):
    """A computation needed a numerical rescue (jitter, clamping); the result may be less accurate."""


class NotPSDError(ValueError):
    """A matrix that should be positive definite could not be factored, even with jitter."""


def psd_safe_cholesky(A: torch.Tensor, upper: bool = False, max_tries: int | None = None) -> torch.Tensor:
    """Cholesky factor of a batch of symmetric PSD matrices, adding jitter only where factoring fails.

    Only the batch members whose factorisation failed get a diagonal jitter, starting at
    ``settings.cholesky_jitter.value(dtype)`` times the mean diagonal magnitude (at least the absolute
    value) and growing x10 per try, up to ``settings.cholesky_max_tries``.

    Args:
        A: symmetric matrices.
        upper: return the upper factor instead.
        max_tries: overrides ``settings.cholesky_max_tries``.

    Returns:
        ``L`` with ``L @ L.mT == A`` (+ jitter where needed).

    Shape:
        ``A``: ``(*B, n, n)``; returns ``(*B, n, n)``.

    Raises:
        NotPSDError: some member still fails after the last try (NaN inputs always do).

    >>> L = psd_safe_cholesky(torch.eye(3, dtype=torch.float64))
    >>> bool(torch.equal(L, torch.eye(3, dtype=torch.float64)))
    True
    """
    L, info = torch.linalg.cholesky_ex(A, upper=upper)
    if not info.count_nonzero().item():  # half the cost of bool(info.any()) (no int -> bool copy)
        return L
    if torch.isnan(A).any():
        raise NotPSDError("psd_safe_cholesky: the matrix contains NaN")
    tries = settings.cholesky_max_tries.value() if max_tries is None else max_tries
    jitter0 = settings.cholesky_jitter.value(A.dtype)
    eye = torch.eye(A.shape[-1], dtype=A.dtype, device=A.device)
    # Jitter relative to the matrix scale so degrees^2 and radians^2 behave alike; never below the absolute value.
    scale = A.diagonal(dim1=-2, dim2=-1).abs().mean(-1).clamp_min(1.0)
    failed = info > 0
    jitter = jitter0
    for _ in range(tries):
        mask = failed.to(A.dtype)[..., None, None]
        A_j = A + mask * (jitter * scale)[..., None, None] * eye
        L_j, info_j = torch.linalg.cholesky_ex(A_j, upper=upper)
        L = torch.where(failed[..., None, None], L_j, L)
        failed = failed & (info_j > 0)
        if not torch.any(failed):
            warnings.warn(
                f"psd_safe_cholesky: matrix not positive definite, added jitter {jitter:.1e} (relative)",
                NumericalWarning,
                stacklevel=2,
            )
            return L
        jitter *= 10.0
    raise NotPSDError(
        f"psd_safe_cholesky: matrix not positive definite after {tries} tries (last jitter {jitter / 10:.1e}); "
        f"{int(failed.sum())} of {failed.numel()} batch members failed"
    )


def _check_shapes(H: torch.Tensor, b: torch.Tensor, mu: torch.Tensor, noise: torch.Tensor) -> None:
    if H.dim() < 3 or b.shape[-2:] != H.shape[-3:-1] or mu.shape[-1] != H.shape[-1] or noise.shape[-1] != H.shape[-2]:
        raise ValueError(
            f"linear-Gaussian shapes do not fit: H {tuple(H.shape)} (*B, T, D, m), b {tuple(b.shape)} (*B, T, D), "
            f"mu {tuple(mu.shape)} (*B, m), noise {tuple(noise.shape)} (*B, D)"
        )


def linear_gaussian_moments(
    H: torch.Tensor, b: torch.Tensor, mu: torch.Tensor, Sigma: torch.Tensor, noise: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and full covariance of the flattened trajectory (eq. 4).

    Args:
        H: basis at the phases. b: offset at the phases. mu, Sigma: latent mean and covariance.
        noise: diagonal observation-noise variances per joint.

    Returns:
        ``(mean, covariance)`` of ``vec(Y)`` (time-major).

    Shape:
        ``H`` ``(*B, T, D, m)``, ``b`` ``(*B, T, D)``, ``mu`` ``(*B, m)``, ``Sigma`` ``(*B, m, m)``,
        ``noise`` ``(*B, D)``; returns ``(*B, T*D)`` and ``(*B, T*D, T*D)``.
    """
    _check_shapes(H, b, mu, noise)
    T, D, m = H.shape[-3:]
    Hf = H.reshape(*H.shape[:-3], T * D, m)
    mean = (Hf @ mu.unsqueeze(-1)).squeeze(-1) + b.reshape(*b.shape[:-2], T * D)
    r = noise.unsqueeze(-2).expand(*noise.shape[:-1], T, D).reshape(*noise.shape[:-1], T * D)
    cov = Hf @ Sigma @ Hf.mT + torch.diag_embed(r)
    return mean, cov


def linear_gaussian_mean_var(
    H: torch.Tensor, b: torch.Tensor, mu: torch.Tensor, Sigma: torch.Tensor, noise: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and per-sample variance of eq. 4 without building the ``T*D x T*D`` covariance.

    ``var[t, d] = H[t, d] Sigma H[t, d]^T + noise[d]`` (``noise=None`` gives the latent part only).

    Shape:
        ``H`` ``(*B, T, D, m)``, ``b`` ``(*B, T, D)``, ``mu`` ``(*B, m)``, ``Sigma`` ``(*B, m, m)``,
        ``noise`` ``(*B, D)``; returns mean ``(*B, T, D)`` and var ``(*B, T, D)``.
    """
    mean = (H @ mu[..., None, :, None]).squeeze(-1) + b
    var = ((H @ Sigma.unsqueeze(-3)) * H).sum(-1)
    if noise is not None:
        var = var + noise.unsqueeze(-2)
    return mean, var


def linear_gaussian_log_prob(
    y: torch.Tensor,
    H: torch.Tensor,
    b: torch.Tensor,
    mu: torch.Tensor,
    Sigma: torch.Tensor | None,
    noise: torch.Tensor,
    scale_tril: torch.Tensor | None = None,
) -> torch.Tensor:
    """Log-density of observed trajectories under eq. 4, by the Woodbury identity when ``m < T*D``.

    .. math::

        \\log p(y) = -\\tfrac12\\big[r^\\top R^{-1} r - u^\\top C^{-1} u + \\log|C| + \\textstyle\\sum \\log R
        + TD \\log 2\\pi\\big],\\quad W = HL,\\; C = I + W^\\top R^{-1} W,\\; u = W^\\top R^{-1} r.

    Args:
        y: observations. H, b: basis and offset at their phases. mu: latent mean.
        Sigma: latent covariance (ignored when ``scale_tril`` is given).
        noise: observation-noise variances per joint.
        scale_tril: a cached Cholesky factor of ``Sigma`` (faster on hot paths).

    With ``m >= T*D`` (e.g. a ProMP against a few observations) the ``T*D x T*D`` covariance is smaller than
    the capacitance matrix, and it is factored directly instead.

    Returns:
        Log-density of each observation set.

    Shape:
        ``y`` ``(*B, T, D)``, ``H`` ``(*B, T, D, m)``, ``b`` ``(*B, T, D)``, ``mu`` ``(*B, m)``,
        ``Sigma``/``scale_tril`` ``(*B, m, m)``, ``noise`` ``(*B, D)``; returns ``(*B,)`` (broadcast).
    """
    _check_shapes(H, b, mu, noise)
    if y.shape[-2:] != H.shape[-3:-1]:
        raise ValueError(f"observations {tuple(y.shape)} do not match the basis {tuple(H.shape)} (*B, T, D, m)")
    L = psd_safe_cholesky(Sigma) if scale_tril is None else scale_tril
    T, D, m = H.shape[-3:]
    Hf = H.reshape(*H.shape[:-3], T * D, m)
    yb = y - b
    r = yb.reshape(*yb.shape[:-2], T * D, 1) - Hf @ mu.unsqueeze(-1)  # (*B, TD, 1)
    W = Hf @ L  # (*B, TD, m)
    if m >= T * D:  # fewer observations than latents: factor the (TD x TD) covariance W W^T + R directly
        R = noise.unsqueeze(-2).expand(*noise.shape[:-1], T, D).reshape(*noise.shape[:-1], T * D)
        Lk = psd_safe_cholesky(W @ W.mT + torch.diag_embed(R))
        z = torch.linalg.solve_triangular(Lk, r, upper=False)
        logdet = 2.0 * Lk.diagonal(dim1=-2, dim2=-1).log().sum(-1)
        return -0.5 * ((z * z).sum((-2, -1)) + logdet + T * D * math.log(2.0 * math.pi))
    # R^-1, time-major (*B, TD, 1)
    rinv = noise.reciprocal().unsqueeze(-2).expand(*noise.shape[:-1], T, D).reshape(*noise.shape[:-1], T * D, 1)
    # One Gram matrix of [W | r] under R^-1 holds C - I, u and r^T R^-1 r; the Cholesky factor of
    # G + I = [[C, u], [u^T, r^T R^-1 r + 1]] is [[Lc, 0], [v^T, l]] with v = Lc^-1 u and
    # l^2 = r^T R^-1 r - |v|^2 + 1 = Mahalanobis + 1: one factorisation, no triangular solve. The +1 keeps the
    # last pivot >= 1 even for an exact fit (r = 0).
    if W.shape[:-1] != r.shape[:-1]:  # torch.broadcast_shapes costs more than this whole function's maths
        W, r = _broadcast_pair(W, r)
    A = torch.cat([W, r], -1)  # (*B, TD, m + 1)
    G = (A * rinv).mT @ A
    G.diagonal(dim1=-2, dim2=-1).add_(1.0)
    d = psd_safe_cholesky(G).diagonal(dim1=-2, dim2=-1)  # (*B, m + 1)
    maha = d[..., m] * d[..., m] - 1.0
    logdet = 2.0 * d[..., :m].log().sum(-1) + T * noise.log().sum(-1)
    return -0.5 * (maha + logdet + T * D * math.log(2.0 * math.pi))


def kron_log_prob(
    y: torch.Tensor, phi: torch.Tensor, information: torch.Tensor, pick: torch.Tensor, log_det_noise: torch.Tensor
) -> torch.Tensor:
    """:func:`linear_gaussian_log_prob` for a Kronecker basis ``H(s_t) = I_D (x) phi_t^T``, ``b = 0`` (a ProMP),
    by the same Woodbury form, from the constants of
    :func:`torchmotion.functional.conditioning_kron.kron_tables` (``H`` never built).

    ``phi`` times the table is ``R^-1/2 [H L | H mu]`` row by row, so ``A = R^-1/2 [W | H mu - y]`` is one product
    and one fused subtraction; the Cholesky factor of ``A^T A + I`` holds ``log|C|`` and the Mahalanobis term as
    in :func:`linear_gaussian_log_prob`. Meant for ``T*D > m`` (where that function takes this form too).

    Args:
        y: observations. phi: basis values at their phases.
        information: ``KronTables.information`` ``(*B, K, D (m + 1))``; pick: ``KronTables.pick_information``
            ``(*B, 1, D, m + 1)``. log_det_noise: ``sum_d log r_d``.

    Shape:
        ``y`` ``(*B, T, D)``, ``phi`` ``(*B, T, K)``, ``log_det_noise`` ``(*B,)``; returns ``(*B,)`` (broadcast).
    """
    T, D = y.shape[-2:]
    m = pick.shape[-1] - 1
    if phi.shape[-2] != T or information.shape[-1] != D * (m + 1) or phi.shape[-1] != information.shape[-2]:
        raise ValueError(f"kron_log_prob: y {tuple(y.shape)} (*B, T, D), phi {tuple(phi.shape)} (*B, T, K) and the "
                         f"table {tuple(information.shape)} (*B, K, D (m + 1)) do not fit")
    E = phi @ information
    E = E.view(*E.shape[:-1], D, m + 1)  # R^-1/2 [H L | H mu], rows (t, d)
    A = torch.addcmul(E, y.unsqueeze(-1), pick, value=-1.0).flatten(-3, -2)  # R^-1/2 [W | -r], (*B, TD, m + 1)
    G = A.mT @ A
    G.diagonal(dim1=-2, dim2=-1).add_(1.0)
    d = psd_safe_cholesky(G).diagonal(dim1=-2, dim2=-1)  # (*B, m + 1)
    last = d[..., m]
    logdet = 2.0 * d[..., :m].log().sum(-1) + T * log_det_noise
    return -0.5 * (last * last - 1.0 + logdet + T * D * math.log(2.0 * math.pi))


def _broadcast_pair(W: torch.Tensor, r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Expand ``W (*B1, n, m)`` and ``r (*B2, n, 1)`` to their common batch shape (torch.broadcast_shapes is slow)."""
    nd = max(W.dim(), r.dim())
    a = (1,) * (nd - W.dim()) + tuple(W.shape[:-2])
    b = (1,) * (nd - r.dim()) + tuple(r.shape[:-2])
    batch = tuple(max(x, y) for x, y in zip(a, b))
    return W.expand(*batch, *W.shape[-2:]), r.expand(*batch, *r.shape[-2:])


def marginal(
    H: torch.Tensor, b: torch.Tensor, mu: torch.Tensor, Sigma: torch.Tensor, noise: torch.Tensor
) -> MultivariateNormal | LowRankMultivariateNormal:
    """The marginal of eq. 4 as a ``torch.distributions`` object over the flattened (time-major) trajectory.

    Low rank (``LowRankMultivariateNormal`` with factor ``H L``) when ``m < T*D``, full ``MultivariateNormal``
    otherwise.

    Shape:
        ``H`` ``(*B, T, D, m)``, ``b`` ``(*B, T, D)``, ``mu`` ``(*B, m)``, ``Sigma`` ``(*B, m, m)``,
        ``noise`` ``(*B, D)``; the distribution has ``batch_shape`` ``*B`` and ``event_shape`` ``(T*D,)``.
    """
    _check_shapes(H, b, mu, noise)
    T, D, m = H.shape[-3:]
    if m < T * D:
        L = psd_safe_cholesky(Sigma)
        W = (H @ L.unsqueeze(-3)).reshape(*H.shape[:-3], T * D, m)
        loc = (H @ mu[..., None, :, None]).squeeze(-1) + b
        r = noise.unsqueeze(-2).expand(*noise.shape[:-1], T, D)
        batch = torch.broadcast_shapes(W.shape[:-2], loc.shape[:-2], r.shape[:-2])
        return LowRankMultivariateNormal(
            loc.reshape(*loc.shape[:-2], T * D).expand(*batch, T * D),
            W.expand(*batch, T * D, m),
            r.reshape(*r.shape[:-2], T * D).expand(*batch, T * D),
            validate_args=False,
        )
    mean, cov = linear_gaussian_moments(H, b, mu, Sigma, noise)
    return MultivariateNormal(mean, scale_tril=psd_safe_cholesky(cov), validate_args=False)
