"""Smooth, strictly monotone time warps on a phase grid, and resampling along them.

A warp maps the common phase grid ``s_k = k / (N - 1)`` to a demonstration's normalised time
``w(s_k) in [0, 1]`` with ``w(0) = 0``, ``w(1) = 1``. Its increments are positive by construction,

.. math:: w_k = \\frac{\\sum_{l < k} \\delta_l}{\\sum_l \\delta_l},
          \\qquad \\delta_l = \\mathrm{softplus}\\big(\\Phi(s_{l+1/2})\\,\\theta + \\beta\\big),

with ``Phi`` the ``K`` normalised Gaussian basis functions (rows sum to one, as ProMP's) evaluated at the
interval midpoints and ``beta = softplus^{-1}(1)``, so ``theta = 0`` is the identity (linear resampling).
"""

from __future__ import annotations

import math

import torch

__all__ = ["gaussian_bases", "warp_bases", "warp_from_params", "resample_along", "invert_monotone", "phase_grid"]

_BETA = math.log(math.e - 1.0)  # softplus(_BETA) == 1


def phase_grid(n: int, dtype=torch.float64, device=None) -> torch.Tensor:
    """``(N,)`` phases ``k / (N - 1)`` from 0 to 1 inclusive."""
    if n < 2:
        raise ValueError(f"a phase grid needs at least 2 samples; got n_samples={n}")
    return torch.linspace(0.0, 1.0, n, dtype=dtype, device=device)


def gaussian_bases(s: torch.Tensor, n_bases: int, width: float | None = None) -> torch.Tensor:
    """Normalised Gaussian bases at phases ``s``: centres ``m / (K - 1)``, std ``width`` (default 1/(K-1)).

    Shape:
        s ``(*S,)`` -> ``(*S, K)``, rows summing to one.
    """
    if n_bases < 1:
        raise ValueError(f"n_bases must be >= 1; got {n_bases}")
    if n_bases == 1:
        return torch.ones(*s.shape, 1, dtype=s.dtype, device=s.device)
    centres = torch.linspace(0.0, 1.0, n_bases, dtype=s.dtype, device=s.device)
    h = width if width is not None else 1.0 / (n_bases - 1)
    logits = -0.5 * ((s.unsqueeze(-1) - centres) / h) ** 2
    return torch.softmax(logits, -1)


def warp_bases(n_samples: int, n_bases: int, dtype=torch.float64, device=None) -> torch.Tensor:
    """``(N-1, K)`` bases at the midpoints of the grid intervals (precompute for repeated warps)."""
    s = phase_grid(n_samples, dtype, device)
    return gaussian_bases(0.5 * (s[1:] + s[:-1]), n_bases)


def warp_from_params(theta: torch.Tensor, n_samples: int, phi: torch.Tensor | None = None) -> torch.Tensor:
    """Strictly increasing warp ``w (*B, N)`` from ``0`` to ``1`` given basis weights ``theta (*B, K)``.

    Args:
        theta: basis weights; zeros give the identity warp.
        n_samples: ``N``.
        phi: optional precomputed :func:`warp_bases`.

    Shape:
        theta ``(*B, K)`` -> ``(*B, N)``.
    """
    if phi is None:
        phi = warp_bases(n_samples, theta.shape[-1], theta.dtype, theta.device)
    inc = torch.nn.functional.softplus(theta @ phi.T + _BETA)  # (*B, N-1) > 0
    cum = torch.cumsum(inc, -1)
    w = torch.cat([torch.zeros_like(cum[..., :1]), cum], -1)
    return w / cum[..., -1:]


def resample_along(values: torch.Tensor, lengths: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
    """Linear interpolation of padded sequences at normalised times (differentiable in positions).

    Args:
        values: ``(B, T_max, D)`` sequences, each valid on its first ``lengths[b]`` samples.
        lengths: ``(B,)`` long, >= 2.
        positions: ``(B, N)`` normalised times in ``[0, 1]`` (0 = first sample, 1 = last valid sample).

    Returns:
        ``(B, N, D)``.
    """
    last = (lengths - 1).to(positions.dtype).unsqueeze(-1)
    x = positions.clamp(0.0, 1.0) * last
    idx = torch.minimum(x.detach().floor(), last - 1).clamp_min(0).long()
    frac = (x - idx.to(x.dtype)).unsqueeze(-1)
    D = values.shape[-1]
    lo = torch.gather(values, 1, idx.unsqueeze(-1).expand(-1, -1, D))
    hi = torch.gather(values, 1, (idx + 1).unsqueeze(-1).expand(-1, -1, D))
    return lo + frac * (hi - lo)


def invert_monotone(t: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Values ``u`` with ``t(u) = s`` for a nondecreasing map sampled as ``t (*B, N)`` on the phase grid.

    Shape:
        t ``(*B, N)`` (from 0 to 1), s ``(N2,)`` -> ``(*B, N2)``.
    """
    N = t.shape[-1]
    grid = phase_grid(N, t.dtype, t.device)
    tc = t.contiguous()
    query = s.to(t.dtype).expand(*t.shape[:-1], s.shape[-1]).contiguous()
    hi = torch.searchsorted(tc, query).clamp(1, N - 1)
    lo = hi - 1
    t_lo, t_hi = tc.gather(-1, lo), tc.gather(-1, hi)
    frac = ((query - t_lo) / (t_hi - t_lo).clamp_min(torch.finfo(t.dtype).tiny)).clamp(0.0, 1.0)
    return grid[lo] + frac * (grid[hi] - grid[lo])
