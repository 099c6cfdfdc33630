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
``m x m`` factored). :func:`condition_kron` is the same update for a Kronecker basis ``H = I_D (x) phi^T`` (a
ProMP) without building ``H``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from torchmotion.functional.gaussian import _broadcast_pair, psd_safe_cholesky

__all__ = ["condition", "condition_kron"]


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


_CONSTANTS: dict = {}


def _constant(kind: str, m: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """A cached ``eye(m)`` (``kind="eye"``) or last unit vector ``e_m`` of length ``m + 1`` (``"pick"``); made
    outside inference mode, so that they may be saved for backward."""
    key = (kind, m, dtype, device)
    value = _CONSTANTS.get(key)
    if value is None:
        with torch.inference_mode(False):
            if kind == "eye":
                value = torch.eye(m, dtype=dtype, device=device)
            else:
                value = torch.zeros(m + 1, dtype=dtype, device=device)
                value[m] = 1.0
        value = _CONSTANTS[key] = value
    return value


def _prior_factor(P: torch.Tensor) -> torch.Tensor | None:
    """The Cholesky factor of the prior for the information form, or None where it is singular: that prior keeps
    the joint form (which needs no square root of it), rather than being jittered."""
    LP, info = torch.linalg.cholesky_ex(P)
    return None if info.count_nonzero().item() else LP


def _predict(Sigma: torch.Tensor, process_noise: float | torch.Tensor) -> torch.Tensor:
    """``Sigma + q I`` (``q`` a number or ``(*B,)``)."""
    eye = _constant("eye", Sigma.shape[-1], Sigma.dtype, Sigma.device)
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
    product), and ``W^T W`` is symmetric by construction (a Gram product), so ``Sigma'`` is as symmetric as ``P``.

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

    the same posterior as the Joseph update, symmetric and PSD by construction (a product ``V V^T``) rather
    than by symmetrisation. One Cholesky factor of the Gram matrix of ``[W | nu]`` under ``R^-1`` plus ``I``,
    ``[[C, u], [u^T, nu^T R^-1 nu + 1]] = [[Lc, 0], [v^T, l]] [[Lc, 0], [v^T, l]]^T``, gives ``Lc``,
    ``v = Lc^-1 u`` and ``l^2 = NIS + 1`` at once (the +1 keeps the last pivot >= 1 for a zero innovation).

    Shape: ``mu`` (*B, m), ``LP`` (*B, m, m), ``Hf`` (*B, n, m), ``R`` (*B, n), ``nu`` (*B, n, 1).
    """
    m = Hf.shape[-1]
    W = Hf @ LP  # (*B, n, m)
    if W.shape[:-1] != nu.shape[:-1]:
        W, nu = _broadcast_pair(W, nu)
    A = torch.cat([W, nu], -1)  # (*B, n, m + 1)
    G = (A / R.unsqueeze(-1)).mT @ A + _constant("eye", m + 1, A.dtype, A.device)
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
    pick = _constant("pick", m, mu.dtype, mu.device)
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


def _mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a @ b``, by ``torch.bmm`` when both are 3-D with the same batch (the hot shapes): matmul's broadcasting
    logic costs more than the product of these small matrices, twice as much under autograd."""
    if a.dim() == 3 and b.dim() == 3 and a.shape[0] == b.shape[0]:
        return torch.bmm(a, b)
    return a @ b


def _kron_joint_update(mu, P, phi, noise, y, tables):
    """:func:`_joint_update` with ``H = I_D (x) phi_t^T``, rows time-major. Shape: as :func:`condition_kron`.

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
    """:func:`_information_update` with ``H = I_D (x) phi_t^T``, rows scaled by ``R^-1/2`` inside the table.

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
