"""Moving-horizon estimation of the phase speed (paper III-C baseline, IV-B reference curve).

Over a horizon of observations ``z_k`` at times since onset ``t_k`` the phase speed minimises

.. math::

    J(v) = \\frac{(v - \\bar v)^2}{\\bar P} + \\sum_k \\frac{|z_k - m(v t_k / T)|^2}{r},
    \\qquad 0 \\le v \\le T / \\max_k t_k

(arrival cost ``(v̄, P̄)``, ``m`` the model mean). Bounded Gauss-Newton: with ``J_k = m'(s_k) t_k / T``,
``Δ = [(v̄ - v)/P̄ + Σ J_k·(z_k - m(s_k))/r] / [1/P̄ + Σ |J_k|²/r]`` and ``v ← clip(v + Δ)``. The moving
horizon uses the last 10 observations; the full horizon (all observations since the onset, arrival cost
the initial ``(v0, P0)``) gives the benchmark curve of the evaluation.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchmotion.functional.phase_filter import DEFAULT_P0, DEFAULT_V0, MeanFn

__all__ = ["mhe_phase_speed", "full_horizon_mhe"]


def mhe_phase_speed(
    elapsed: Tensor,
    observations: Tensor,
    mask: Tensor,
    mean_fn: MeanFn,
    duration: Tensor,
    noise_variance: Tensor,
    prior_speed: Tensor,
    prior_variance: Tensor | float,
    *,
    init: Tensor | None = None,
    tol: float = 1e-6,
    max_iter: int = 50,
) -> Tensor:
    """Bounded Gauss-Newton MHE of the phase speed of every model over a horizon of observations.

    Args:
        elapsed: times since the onset of the horizon's observations (seconds).
        observations: the observations. mask: True for the samples in the horizon.
        mean_fn: ``s (*B, T, M) -> (m(s), m'(s)) (*B, T, M, D)``.
        duration: ``T_nom`` per model. noise_variance: ``r`` per model.
        prior_speed, prior_variance: the arrival cost ``(v̄, P̄)``.
        init: starting point of the iterations (default ``prior_speed``).

    Returns:
        The estimated phase speed.

    Shape:
        elapsed: (*B, T); observations: (*B, T, D); mask: (*B, T); prior_speed: (*B, M) -> (*B, M).
    """
    ratio = elapsed.unsqueeze(-1) / duration  # (*B, T, M)
    maskf = mask.to(observations.dtype).unsqueeze(-1)  # (*B, T, 1)
    tmax = (ratio * maskf).amax(-2)  # (*B, M)
    v_max = torch.where(tmax > 0, 1.0 / tmax.clamp_min(torch.finfo(tmax.dtype).tiny), torch.full_like(tmax, 1e6))
    z = observations.unsqueeze(-2)  # (*B, T, 1, D)
    v = prior_speed if init is None else init
    done = torch.zeros(v.shape, dtype=torch.bool, device=v.device)  # per-problem stop: batch-independent
    for _ in range(max_iter):
        mean, dmean = mean_fn(v.unsqueeze(-2) * ratio)
        jac = dmean * ratio.unsqueeze(-1)
        resid = z - mean
        grad = ((jac * resid).sum(-1) * maskf).sum(-2) / noise_variance + (prior_speed - v) / prior_variance
        hess = ((jac * jac).sum(-1) * maskf).sum(-2) / noise_variance + 1.0 / prior_variance
        v_next = torch.minimum((v + grad / hess).clamp_min(0.0), v_max)
        v_next = torch.where(done, v, v_next)
        done = done | ((v_next - v).detach().abs() < tol)
        v = v_next
        if bool(done.all()):
            break
    return v


def full_horizon_mhe(
    elapsed: Tensor,
    observations: Tensor,
    mean_fn: MeanFn,
    duration: Tensor,
    noise_variance: Tensor,
    *,
    v0: float = DEFAULT_V0,
    P0: float = DEFAULT_P0,
    mask: Tensor | None = None,
    max_iter: int = 50,
) -> Tensor:
    """The reference phase-speed curve: at every time ``n`` the MHE over all observations ``0..n``.

    All ``T`` problems are solved at once (a ``T x T`` lower-triangular horizon mask), each by bounded
    Gauss-Newton started from ``v0``.

    Args:
        elapsed: times since onset of the motion's samples. observations: the samples.
        mean_fn, duration, noise_variance: as :func:`mhe_phase_speed`.
        v0, P0: the arrival cost at the onset (the IEKF's initial state).
        mask: True for real samples (padding of shorter motions).

    Returns:
        The curve ``v_n`` per model.

    Shape:
        elapsed: (*B, T); observations: (*B, T, D) -> (*B, T, M).
    """
    T = elapsed.shape[-1]
    horizon = torch.ones(T, T, dtype=torch.bool, device=elapsed.device).tril()  # [n, k]: k <= n
    if mask is not None:
        horizon = horizon & mask.unsqueeze(-2)
    M = duration.shape[-1]
    prior = torch.full((*elapsed.shape[:-1], T, M), v0, dtype=observations.dtype, device=observations.device)
    return mhe_phase_speed(
        elapsed.unsqueeze(-2).expand(*elapsed.shape[:-1], T, T),
        observations.unsqueeze(-3).expand(*observations.shape[:-2], T, *observations.shape[-2:]),
        horizon.expand(*elapsed.shape[:-1], T, T),
        mean_fn, duration, noise_variance, prior, P0, max_iter=max_iter,
    )
