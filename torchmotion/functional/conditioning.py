"""Kalman conditioning of a linear-Gaussian trajectory model on observations (paper eqs. 8-10, III-E).

With the constant process model of the paper, one conditioning step is a Kalman predict (add the process
noise ``q I_m``, ``q = rho_cond^2``) followed by the update

.. math::

    S = H P H^\\top + R,\\quad K = P H^\\top S^{-1},\\quad \\mu' = \\mu + K (y - H\\mu - b),\\quad
    \\Sigma' = (I - K H) P (I - K H)^\\top + K R K^\\top,

with the covariance in Joseph form (stays symmetric PSD in float32) and the normalised innovation squared
``NIS = nu^T S^{-1} nu`` (chi-square with ``T*D`` degrees of freedom when the model is consistent).
``S`` is factored by Cholesky; nothing is inverted.
"""

from __future__ import annotations

import torch

from torchmotion.functional.gaussian import psd_safe_cholesky

__all__ = ["condition"]


def condition(
    mu: torch.Tensor,
    Sigma: torch.Tensor,
    H: torch.Tensor,
    b: torch.Tensor,
    noise: torch.Tensor,
    y: torch.Tensor,
    process_noise: float | torch.Tensor = 0.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Condition ``x ~ N(mu, Sigma)`` on ``y = H x + b + eps``, ``eps ~ N(0, diag(noise))``.

    Args:
        mu: latent mean. Sigma: latent covariance.
        H: basis at the observed phases. b: offset at the observed phases.
        noise: observation-noise variances per joint (``Sigma_y_obs``).
        y: the observations.
        process_noise: variance ``q = rho_cond^2`` added to ``Sigma`` before the update (scalar or ``(*B,)``).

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
    if torch.is_tensor(process_noise) or process_noise != 0.0:
        q = torch.as_tensor(process_noise, dtype=Sigma.dtype, device=Sigma.device)
        P = Sigma + q[..., None, None] * torch.eye(m, dtype=Sigma.dtype, device=Sigma.device)
    else:
        P = Sigma
    Hf = H.reshape(*H.shape[:-3], T * D, m)
    # time-major (*B, T*D) noise variances
    R = noise if T == 1 else noise.unsqueeze(-2).expand(*noise.shape[:-1], T, D).reshape(*noise.shape[:-1], T * D)
    yb = y - b
    nu = yb.reshape(*yb.shape[:-2], T * D, 1) - Hf @ mu.unsqueeze(-1)  # innovation (*B, TD, 1)
    HP = Hf @ P  # (*B, TD, m)
    S = HP @ Hf.mT + torch.diag_embed(R)
    Ls = psd_safe_cholesky(S)
    # Two triangular solves instead of cholesky_solve (much faster on batches of small matrices).
    W = torch.linalg.solve_triangular(Ls, HP, upper=False)  # Ls^-1 H P
    w = torch.linalg.solve_triangular(Ls, nu, upper=False)  # Ls^-1 nu, so NIS = |w|^2
    Kt = torch.linalg.solve_triangular(Ls.mT, W, upper=True)  # K^T = S^-1 H P
    K = Kt.mT
    mu_new = mu + (W.mT @ w).squeeze(-1)  # K nu = (H P)^T S^-1 nu
    # Joseph form (I - KH) P (I - KH)^T + K R K^T, associated as AP - (AP H^T - K R) K^T with AP = P - K (HP):
    # the same expression for any gain K (so it keeps Joseph's first-order insensitivity to errors in K), in
    # O(m^2 TD) instead of O(m^3).
    AP = P - K @ HP
    Sigma_new = AP - (AP @ Hf.mT - K * R.unsqueeze(-2)) @ Kt
    Sigma_new = 0.5 * (Sigma_new + Sigma_new.mT)
    nis = (w * w).sum((-2, -1))
    return mu_new, Sigma_new, nis
