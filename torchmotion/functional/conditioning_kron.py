"""Kalman conditioning for a Kronecker basis ``H = I_D (x) phi_t^T`` (a ProMP), without building ``H``.

The same update as :func:`torchmotion.functional.conditioning.condition` (Kalman predict with ``q I_m``, then the
square-root or the square-root information form), with every product by ``H`` done as one product by the basis
values ``phi`` on tables regrouped by basis index (:func:`kron_tables`, reusable while the prior and noise hold).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from torchmotion.functional._constants import cached
from torchmotion.functional.conditioning import _gram_corners, _mm, _predict, _prior_factor
from torchmotion.functional.gaussian import psd_safe_cholesky

__all__ = ["KronTables", "kron_tables", "condition_kron"]


class KronTables(NamedTuple):
    """Constants of :func:`condition_kron` for one prior and noise (:func:`kron_tables`; reuse while they hold).

    ``joint`` ``(*B, K, D*w)``: ``[P | mu]`` (``w = m + 1``), or ``[P | mu | L]`` (``w = 2m + 1``, ``L`` the
    prior's Cholesky factor) when it is known, regrouped by basis index: ``joint[k, d w + j] = [P | mu | L][d K + k,
    j]``, so that ``phi_t^T`` times it is row ``(t, d)`` of ``[H P | H mu | H L]`` for every joint at once (one
    plain matrix product). ``pick`` ``(m+1,)``: the unit vector of the last column. ``noise_diag`` ``(*B, D, D)``:
    ``diag(noise)``. ``information`` (or None): ``[L | mu]`` regrouped likewise with joint ``d``'s rows scaled by
    ``r_d^-1/2``; ``pick_information`` ``(*B, 1, D, m+1)``: ``r_d^-1/2`` in the last column; ``scale_tril_t``
    ``(*B, m+1, m)``: ``[L^T; 0]``.
    """

    joint: torch.Tensor | None
    pick: torch.Tensor
    noise_diag: torch.Tensor
    information: torch.Tensor | None = None
    pick_information: torch.Tensor | None = None
    scale_tril_t: torch.Tensor | None = None


def _last_unit(m: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """The last unit vector ``e_m`` of length ``m + 1`` (``KronTables.pick``)."""
    value = torch.zeros(m + 1, dtype=dtype, device=device)
    value[m] = 1.0
    return value


def _regrouped(parts: list[torch.Tensor], D: int) -> torch.Tensor:
    """``[F_1 | F_2 | ...]`` (*B, m, w) as (*B, K, D, w): row ``d K + k`` goes to ``[k, d]``."""
    batch = parts[0].shape[:-2]
    if any(p.shape[:-2] != batch for p in parts):
        batch = torch.broadcast_shapes(*(p.shape[:-2] for p in parts))
        parts = [p.expand(*batch, *p.shape[-2:]) for p in parts]
    F = torch.cat(parts, -1)
    m, w = F.shape[-2:]
    return F.view(*batch, D, m // D, w).transpose(-3, -2)


def kron_tables(
    mu: torch.Tensor,
    Sigma: torch.Tensor | None,
    noise: torch.Tensor,
    scale_tril: torch.Tensor | None = None,
) -> KronTables:
    """The constants of :func:`condition_kron` for the prior ``N(mu, Sigma)`` and the noise (see :class:`KronTables`).

    ``Sigma=None`` skips the joint-form table, ``scale_tril=None`` (the prior's Cholesky factor) the
    information-form ones.

    Shape:
        ``mu`` ``(*B, m)``, ``Sigma``/``scale_tril`` ``(*B, m, m)``, ``noise`` ``(*B, D)``.
    """
    D = noise.shape[-1]
    m = mu.shape[-1]
    pick = cached(("kron_pick", m, mu.dtype, mu.device), lambda: _last_unit(m, mu.dtype, mu.device))
    joint = None
    if Sigma is not None:
        parts = [Sigma, mu.unsqueeze(-1)] + ([] if scale_tril is None else [scale_tril])
        joint = _regrouped(parts, D).flatten(-2)
    tables = KronTables(joint, pick, torch.diag_embed(noise))
    if scale_tril is None:
        return tables
    rs = noise.rsqrt()  # R^-1/2 per joint
    information = (_regrouped([scale_tril, mu.unsqueeze(-1)], D) * rs[..., None, :, None]).flatten(-2)
    scale_tril_t = torch.nn.functional.pad(scale_tril.mT, (0, 0, 0, 1))  # [L^T; 0]
    return tables._replace(information=information, pick_information=(rs[..., :, None] * pick).unsqueeze(-3),
                           scale_tril_t=scale_tril_t)


def condition_kron(
    mu: torch.Tensor,
    Sigma: torch.Tensor,
    phi: torch.Tensor,
    noise: torch.Tensor,
    y: torch.Tensor,
    process_noise: float | torch.Tensor = 0.0,
    scale_tril: torch.Tensor | None = None,
    tables: KronTables | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`condition` for ``H(s_t) = I_D (x) phi_t^T`` and ``b = 0`` (a ProMP) without building ``H``.

    With the weights joint-major (``x[d K + k]``), row ``(t, d)`` of ``H P`` is ``phi_t^T P[d K:(d + 1) K, :]``
    and ``(H P H^T)[(t, d), (u, e)] = (H P)[(t, d), e K:(e + 1) K] phi_u``: contractions of ``P`` with ``phi``
    (``D`` times fewer products than with the block-diagonal ``H``, none with its zeros), and ``H P`` and
    ``H mu`` come from one product with ``[P | mu]`` (:class:`KronTables`, cacheable per prior). The same update
    forms and choice as :func:`condition` (square-root information form for ``T*D >= m``, else the joint
    square-root form), so the same posterior and NIS to round-off.

    Args:
        mu, Sigma: latent mean and covariance (``m = D K``). phi: basis values at the observed phases.
        noise: observation-noise variances per joint. y: the observations.
        process_noise, scale_tril: as in :func:`condition`.
        tables: :func:`kron_tables` of ``(mu, Sigma, noise, scale_tril)``, cached by the caller (ignored with
            process noise, which changes the prior).

    Returns:
        ``(mu', Sigma', nis)`` as :func:`condition`.

    Shape:
        ``mu`` ``(*B, m)``, ``Sigma`` ``(*B, m, m)``, ``phi`` ``(*B, T, K)``, ``noise`` ``(*B, D)``,
        ``y`` ``(*B, T, D)``; returns ``(*B, m)``, ``(*B, m, m)``, ``(*B,)`` (batch dims broadcast).
    """
    if phi.dim() < 2 or y.dim() < 2:
        raise ValueError(f"condition_kron: phi {tuple(phi.shape)} must be (*B, T, K), y {tuple(y.shape)} (*B, T, D)")
    T, K = phi.shape[-2:]
    D = y.shape[-1]
    m = D * K
    if y.shape[-2] != T or noise.shape[-1] != D or mu.shape[-1] != m or Sigma.shape[-2:] != (m, m):
        raise ValueError(
            f"condition_kron: shapes do not fit: mu {tuple(mu.shape)} (*B, D*K), Sigma {tuple(Sigma.shape)}, "
            f"phi {tuple(phi.shape)} (*B, T, K), noise {tuple(noise.shape)} (*B, D), y {tuple(y.shape)} (*B, T, D)"
        )
    if torch.is_tensor(process_noise) or process_noise != 0.0:
        P = _predict(Sigma, process_noise)
        scale_tril = None
        if tables is not None:  # only the parts that depend on the noise alone still hold
            tables = tables._replace(joint=None, information=None, scale_tril_t=None)
    else:
        P = Sigma
    if T * D >= m and not torch.jit.is_tracing():
        if tables is None or tables.information is None:
            if scale_tril is None:
                scale_tril = _prior_factor(P)
            if scale_tril is not None:
                tables = kron_tables(mu, None, noise, scale_tril)
        if tables is not None and tables.information is not None:
            return _kron_information_update(mu, phi, y, tables)
    if tables is None:
        tables = kron_tables(mu, P, noise)
    elif tables.joint is None:  # the noise's parts given, the prior's made here
        tables = tables._replace(joint=_regrouped([P, mu.unsqueeze(-1)], D).flatten(-2))
    return _kron_joint_update(mu, P, phi, noise, y, tables)


def _kron_joint_update(mu, P, phi, noise, y, tables):
    """``conditioning._joint_update`` with ``H = I_D (x) phi_t^T``, rows time-major. Shape: as :func:`condition_kron`.

    ``S = H P H^T + R`` is ``(H L)(H L)^T + R`` where the table holds ``L`` (PSD by construction, one product),
    else the contraction ``(H P)[(t, d), e K:(e + 1) K] phi_u``.
    """
    T, K = phi.shape[-2:]
    D = y.shape[-1]
    m, n = D * K, T * D
    w = tables.joint.shape[-1] // D  # m + 1, or 2m + 1 with H L
    E = _mm(phi, tables.joint)  # (*B, T, D w): rows (t, d) of [H P | H mu (| H L)]
    if T == 1:  # one observation set (the hot path): fewer, plainer views
        batch = E.shape[:-2]
        E = E.view(*batch, D, w)
        A = torch.addcmul(E[..., :m + 1], y.mT, tables.pick, value=-1.0)  # [H P | -nu]
        R = tables.noise_diag
    else:
        batch = E.shape[:-2]
        E = E.view(*batch, T, D, w)
        A = torch.addcmul(E[..., :m + 1], y.unsqueeze(-1), tables.pick, value=-1.0).flatten(-3, -2)
        R = torch.diag_embed(noise.unsqueeze(-2).expand(*noise.shape[:-1], T, D).reshape(*noise.shape[:-1], n))
    if w > m + 1:
        HL = E[..., m + 1:]
        if T > 1:
            HL = HL.reshape(*batch, n, m)  # a view: (t, d) rows merge
        S = torch.baddbmm(R, HL, HL.mT) if HL.dim() == 3 and R.shape == (HL.shape[0], n, n) else HL @ HL.mT + R
    elif T == 1:
        S = _mm(E[..., :m].reshape(*batch, D * D, K), phi.mT).view(*batch, D, D) + R  # [d, e]
    else:
        HPphi = E[..., :m].unflatten(-1, (D, K)).flatten(-4, -3) @ phi.mT.unsqueeze(-3)  # [(t, d), e, u]
        S = HPphi.transpose(-1, -2).reshape(*HPphi.shape[:-2], n) + R
    Ls = psd_safe_cholesky(S)
    X = torch.linalg.solve_triangular(Ls, A, upper=False)  # Ls^-1 [H P | -nu]
    WW, Ww, ww = _gram_corners(X)
    return mu - Ww, P - WW, ww


def _kron_information_update(mu, phi, y, tables):
    """``conditioning._information_update`` with ``H = I_D (x) phi_t^T``, rows scaled by ``R^-1/2`` inside the table.

    Shape: as :func:`condition_kron`.
    """
    T, K = phi.shape[-2:]
    D = y.shape[-1]
    m = D * K
    E = _mm(phi, tables.information).unflatten(-1, (D, m + 1))  # R^-1/2 [H L | H mu], (*B, T, D, m + 1)
    A = torch.addcmul(E, y.unsqueeze(-1), tables.pick_information, value=-1.0).flatten(-3, -2)  # R^-1/2 [W | -nu]
    G = _mm(A.mT, A)
    G.diagonal(dim1=-2, dim2=-1).add_(1.0)  # + I, in place on a fresh product (its backward does not need it)
    Lg = psd_safe_cholesky(G)  # [[Lc, 0], [v^T, l]], v = -(the v of _information_update): the innovation's sign
    # Lg^-1 [L^T; 0] = [[Vt], [-v^T Vt / l]]: the factor V^T and the mean step from one triangular solve
    Y = torch.linalg.solve_triangular(Lg, tables.scale_tril_t, upper=False)
    Vt, last = Y[..., :m, :], Lg[..., m, m]
    return torch.addcmul(mu, last.unsqueeze(-1), Y[..., m, :]), _mm(Vt.mT, Vt), last * last - 1.0
