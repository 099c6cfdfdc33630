"""Kalman conditioning of a linear-Gaussian trajectory model on observations (paper eqs. 8-10, III-E).

With the constant process model of the paper, one conditioning step is a Kalman predict (add the process
noise ``q I_m``, ``q = rho_cond^2``) followed by the update

.. math::

    S = H P H^\\top + R,\\quad K = P H^\\top S^{-1},\\quad \\mu' = \\mu + K (y - H\\mu - b),\\quad
    \\Sigma' = (I - K H) P = P - P H^\\top S^{-1} H P,

and the normalised innovation squared ``NIS = nu^T S^{-1} nu`` (chi-square with ``T*D`` degrees of freedom when
the model is consistent). Nothing is inverted; three exact forms of the same posterior, each taken where it is
cheapest (all tested against brute-force conditioning of the joint Gaussian): a single scalar observation
(``T*D = 1``) takes the sequential update (:func:`_sequential_update`, no factorisation, Joseph form), fewer
scalars than latents the square-root form ``Sigma' = P - W^T W``, ``W = Ls^-1 H P`` (:func:`_joint_update`,
``S = Ls Ls^T`` factored), and ``T*D >= m`` the square-root information form (:func:`_information_update`, only
``m x m`` factored). The same update for a Kronecker basis ``H = I_D (x) phi^T`` (a ProMP) without building ``H`` is
:func:`torchmotion.functional.conditioning_kron.condition_kron`.
"""

from __future__ import annotations

import torch

from torchmotion.functional._constants import eye as _eye
from torchmotion.functional.gaussian import _broadcast_pair, psd_safe_cholesky

__all__ = ["condition"]


def condition(
    mu: torch.Tensor,
    Sigma: torch.Tensor,
    H: torch.Tensor,
    b: torch.Tensor,
    noise: torch.Tensor,
    y: torch.Tensor,
    process_noise: float | torch.Tensor = 0.0,
    scale_tril: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Condition ``x ~ N(mu, Sigma)`` on ``y = H x + b + eps``, ``eps ~ N(0, diag(noise))``.

    Args:
        mu: latent mean. Sigma: latent covariance.
        H: basis at the observed phases. b: offset at the observed phases.
        noise: observation-noise variances per joint (``Sigma_y_obs``).
        y: the observations.
        process_noise: variance ``q = rho_cond^2`` added to ``Sigma`` before the update (scalar or ``(*B,)``).
        scale_tril: optional cached Cholesky factor of ``Sigma`` (used only without process noise, where the
            information form needs it): saves one factorisation on hot paths.

    Returns:
        ``(mu', Sigma', nis)``: conditioned mean and covariance and the NIS of the innovation.

    Shape:
        ``mu`` ``(*B, m)``, ``Sigma`` ``(*B, m, m)``, ``H`` ``(*B, T, D, m)``, ``b`` ``(*B, T, D)``,
        ``noise`` ``(*B, D)``, ``y`` ``(*B, T, D)``; returns ``(*B, m)``, ``(*B, m, m)``, ``(*B,)``
        (batch dims broadcast).

    >>> mu, Sigma = torch.zeros(1, dtype=torch.float64), torch.eye(1, dtype=torch.float64)
    >>> H = torch.ones(1, 1, 1, dtype=torch.float64)
    >>> m, S, nis = condition(mu, Sigma, H, torch.zeros(1, 1, dtype=torch.float64),
    ...                       torch.ones(1, dtype=torch.float64), torch.full((1, 1), 2.0, dtype=torch.float64))
    >>> round(float(m), 12), round(float(S), 12), round(float(nis), 12)
    (1.0, 0.5, 2.0)
    """
    if H.dim() < 3 or y.shape[-2:] != H.shape[-3:-1] or b.shape[-2:] != H.shape[-3:-1]:
        raise ValueError(
            f"condition: shapes do not fit: H {tuple(H.shape)} (*B, T, D, m), b {tuple(b.shape)} (*B, T, D), "
            f"y {tuple(y.shape)} (*B, T, D)"
        )
    if mu.shape[-1] != H.shape[-1] or Sigma.shape[-2:] != (H.shape[-1], H.shape[-1]) or noise.shape[-1] != H.shape[-2]:
        raise ValueError(
            f"condition: mu {tuple(mu.shape)}, Sigma {tuple(Sigma.shape)}, noise {tuple(noise.shape)} do not fit "
            f"H {tuple(H.shape)} (*B, T, D, m)"
        )
    T, D, m = H.shape[-3:]
    n = T * D
    if torch.is_tensor(process_noise) or process_noise != 0.0:
        P = _predict(Sigma, process_noise)
        scale_tril = None  # the factor of Sigma is not one of P
    else:
        P = Sigma
    Hf = H.reshape(*H.shape[:-3], n, m)
    # time-major (*B, T*D) noise variances
    R = noise if T == 1 else noise.unsqueeze(-2).expand(*noise.shape[:-1], T, D).reshape(*noise.shape[:-1], n)
    yb = y - b
    nu = yb.reshape(*yb.shape[:-2], n, 1) - _mm(Hf, mu.unsqueeze(-1))  # innovation (*B, TD, 1)
    if n <= SEQUENTIAL_MAX:
        return _sequential_update(mu, P, Hf, R, nu)
    # At least as many scalars as latents: the m x m information form is the smaller system. Not when tracing:
    # its data-dependent fallback would be frozen into the trace.
    if n >= m and not torch.jit.is_tracing():
        LP = scale_tril if scale_tril is not None else _prior_factor(P)
        if LP is not None:
            return _information_update(mu, LP, Hf, R, nu)
    return _joint_update(mu, P, Hf, R, nu)


def _prior_factor(P: torch.Tensor) -> torch.Tensor | None:
    """The Cholesky factor of the prior for the information form, or None where it is singular: that prior keeps
    the joint form (which needs no square root of it), rather than being jittered."""
    LP, info = torch.linalg.cholesky_ex(P)
    return None if info.count_nonzero().item() else LP


def _predict(Sigma: torch.Tensor, process_noise: float | torch.Tensor) -> torch.Tensor:
    """``Sigma + q I`` (``q`` a number or ``(*B,)``)."""
    eye = _eye(Sigma.shape[-1], Sigma.dtype, Sigma.device)
    if torch.is_tensor(process_noise):
        return Sigma + process_noise.to(dtype=Sigma.dtype, device=Sigma.device)[..., None, None] * eye
    return torch.add(Sigma, eye, alpha=float(process_noise))


# Up to this many scalar observations the sequential update (no factorisation, ~11 small ops per scalar) is the
# faster one: measured on 3 models, m = 40 or 5, one thread, it takes ~0.6x the joint update's time for one
# scalar, the same for two and more beyond (the joint update's ~20 ops serve any number).
SEQUENTIAL_MAX = 1


def _joint_update(mu, P, Hf, R, nu):
    """All ``n`` scalar observations at once: ``S`` (n x n) factored by Cholesky, square-root covariance form.

    With ``Ls Ls^T = S = H P H^T + R``, ``W = Ls^-1 H P`` and ``w = Ls^-1 nu``,

        Sigma' = P - W^T W,   mu' = mu + W^T w,   NIS = |w|^2,

    the exact posterior (``W^T W = P H^T S^-1 H P``). All three come from one Gram matrix
    ``X^T X = [[W^T W, W^T w], [w^T W, |w|^2]]`` of ``X = Ls^-1 [H P | nu]`` (one triangular solve, one
    product). ``W^T W`` is a Gram product, symmetric in exact arithmetic; a BLAS kernel may sum its ``(i, j)`` and
    ``(j, i)`` entries in different orders, so ``Sigma'`` is symmetric to round-off, not bit for bit (every reader
    factors or reads one triangle, so nothing needs more).

    Shape: ``mu`` (*B, m), ``P`` (*B, m, m), ``Hf`` (*B, n, m), ``R`` (*B, n), ``nu`` (*B, n, 1).
    """
    HP = _mm(Hf, P)  # (*B, n, m)
    S = _mm(HP, Hf.mT) + torch.diag_embed(R)
    Ls = psd_safe_cholesky(S)
    if HP.shape[:-1] != nu.shape[:-1]:
        HP, nu = _broadcast_pair(HP, nu)
    X = torch.linalg.solve_triangular(Ls, torch.cat([HP, nu], -1), upper=False)  # Ls^-1 [H P | nu]
    WW, Ww, ww = _gram_corners(X)
    return mu + Ww, P - WW, ww


def _gram_corners(X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``W^T W``, ``W^T w`` and ``|w|^2`` of ``X = [W | w]`` (*B, n, m + 1): the corners of one Gram product, read
    as strided views (one view op each instead of two indexing ops)."""
    G = _mm(X.mT, X)
    m = G.shape[-1] - 1
    batch, strides = G.shape[:-2], G.stride()[:-2]
    sr, sc = G.stride()[-2:]
    off = G.storage_offset()
    return (G.as_strided((*batch, m, m), (*strides, sr, sc), off),
            G.as_strided((*batch, m), (*strides, sr), off + m * sc),
            G.as_strided(batch, strides, off + m * (sr + sc)))


def _information_update(mu, LP, Hf, R, nu):
    """Square-root information form: only ``m x m`` matrices are factored, however many observations.

    With ``LP LP^T = P``, ``W = H LP`` and ``C = I + W^T R^-1 W``,

        Sigma' = (P^-1 + H^T R^-1 H)^-1 = LP C^-1 LP^T = V V^T,   V = LP Lc^-T,
        mu' = mu + V Lc^-1 W^T R^-1 nu,   NIS = nu^T R^-1 nu - |Lc^-1 W^T R^-1 nu|^2 (Woodbury),

    the same posterior as the Joseph update, PSD by construction (a product ``V V^T``, symmetric to round-off)
    rather than by symmetrisation. One Cholesky factor of the Gram matrix of ``[W | nu]`` under ``R^-1`` plus ``I``,
    ``[[C, u], [u^T, nu^T R^-1 nu + 1]] = [[Lc, 0], [v^T, l]] [[Lc, 0], [v^T, l]]^T``, gives ``Lc``,
    ``v = Lc^-1 u`` and ``l^2 = NIS + 1`` at once (the +1 keeps the last pivot >= 1 for a zero innovation).

    Shape: ``mu`` (*B, m), ``LP`` (*B, m, m), ``Hf`` (*B, n, m), ``R`` (*B, n), ``nu`` (*B, n, 1).
    """
    m = Hf.shape[-1]
    W = Hf @ LP  # (*B, n, m)
    if W.shape[:-1] != nu.shape[:-1]:
        W, nu = _broadcast_pair(W, nu)
    A = torch.cat([W, nu], -1)  # (*B, n, m + 1)
    G = (A / R.unsqueeze(-1)).mT @ A + _eye(m + 1, A.dtype, A.device)
    Lg = psd_safe_cholesky(G)
    Lc, v = Lg[..., :m, :m], Lg[..., m:, :m]  # v: (*B, 1, m), the row u^T Lc^-T
    Vt = torch.linalg.solve_triangular(Lc, LP.mT, upper=False)  # V^T = Lc^-1 LP^T
    mu_new = mu + (v @ Vt).squeeze(-2)  # V v
    Sigma_new = Vt.mT @ Vt
    last = Lg[..., m, m]
    return mu_new, Sigma_new, last * last - 1.0


def _sequential_update(mu, P, Hf, R, nu):
    """The ``n`` scalar observations one after another: exact for diagonal observation noise.

    With diagonal ``R`` the scalars are conditionally independent given ``x``, so updating on them in turn gives
    the joint posterior, and the NIS splits into ``sum_i e_i^2 / s_i`` over the sequential innovations (the
    Cholesky factorisation of ``S`` done by hand, one pivot per scalar). Each step is the Joseph form for one
    scalar with gain ``k = g / s`` (``g = P h^T``, ``s = h P h^T + r``):

        (I - k h) P (I - k h)^T + r k k^T = P - k g^T - (g - s k) k^T,

    exact for any ``k`` (``g - s k`` is zero only for the optimal gain, so it is kept, as Joseph keeps it).

    Shape: ``mu`` (*B, m), ``P`` (*B, m, m), ``Hf`` (*B, n, m), ``R`` (*B, n), ``nu`` (*B, n, 1).
    """
    n = Hf.shape[-2]
    Ht = Hf.mT  # (*B, m, n): columns h_i^T
    delta = nis = None  # accumulated mean correction (*B, m, 1) and NIS (*B, 1, 1)
    for i in range(n):
        h = Ht[..., i:i + 1]  # (*B, m, 1)
        g = P @ h  # P h^T
        s = (h * g).sum(-2, keepdim=True) + R[..., i:i + 1, None]  # (*B, 1, 1); products, not matmuls: cheaper
        e = nu[..., i:i + 1, :]  # sequential innovation against the mean updated so far
        if delta is not None:
            e = e - (h * delta).sum(-2, keepdim=True)
        k = g / s
        delta = k * e if delta is None else torch.addcmul(delta, k, e)
        # P - k g^T - (g - s k) k^T as two broadcast outer products (no matmul for a rank-1 term)
        P = torch.addcmul(torch.addcmul(P, k, g.mT, value=-1.0), torch.addcmul(g, k, s, value=-1.0), k.mT,
                          value=-1.0)
        term = e * e / s
        nis = term if nis is None else nis + term
    Sigma_new = (P + P.mT) * 0.5
    return mu + delta.squeeze(-1), Sigma_new, nis.reshape(nis.shape[:-2])


def _mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a @ b``, by ``torch.bmm`` when both are 3-D with the same batch (the hot shapes): matmul's broadcasting
    logic costs more than the product of these small matrices, twice as much under autograd."""
    if a.dim() == 3 and b.dim() == 3 and a.shape[0] == b.shape[0]:
        return torch.bmm(a, b)
    return a @ b
