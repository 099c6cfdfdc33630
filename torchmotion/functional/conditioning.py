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
    eye = torch.eye(m, dtype=Sigma.dtype, device=Sigma.device)
    q = torch.as_tensor(process_noise, dtype=Sigma.dtype, device=Sigma.device)
    P = Sigma + q[..., None, None] * eye if (q.dim() > 0 or float(q) != 0.0) else Sigma
    Hf = H.reshape(*H.shape[:-3], T * D, m)
    R = noise.unsqueeze(-2).expand(*noise.shape[:-1], T, D).reshape(*noise.shape[:-1], T * D)
    yb = y - b
    nu = yb.reshape(*yb.shape[:-2], T * D) - (Hf @ mu.unsqueeze(-1)).squeeze(-1)
    HP = Hf @ P  # (*B, TD, m)
    S = HP @ Hf.mT + torch.diag_embed(R)
    Ls = psd_safe_cholesky(S)
    Kt = torch.cholesky_solve(HP, Ls)  # K^T = S^-1 H P, (*B, TD, m)
    K = Kt.mT
    mu_new = mu + (K @ nu.unsqueeze(-1)).squeeze(-1)
    A = eye - K @ Hf
    Sigma_new = A @ P @ A.mT + (K * R.unsqueeze(-2)) @ Kt
    Sigma_new = 0.5 * (Sigma_new + Sigma_new.mT)
    w = torch.linalg.solve_triangular(Ls, nu.unsqueeze(-1), upper=False).squeeze(-1)
    nis = (w * w).sum(-1)
    return mu_new, Sigma_new, nis
