"""The forecast's band parameter: how much wider than the conditioned model the predictive spread of the future is.

The conditioned model's eq. 4 spread ignores what it cannot see: the phase estimate's error, which grows with how
far ahead the forecast looks, and the gap between a held-out person and the training cohort. Measured on the
paper-like data (8 folds, phase belief), its 95 % band covers 64-78 % of the true future, and the coverage falls
with the horizon (ProMP at 80 %: 95 % over the first third of the remainder, 61 % over the last third).

The band parameter is a standard-deviation multiplier of each forecast component,

.. math::

    k(p, \\tau) = a(p)\\,(1 + b(p)\\,\\tau),

with ``p`` the selected model's progress when the forecast is made, ``tau`` the seconds ahead, and ``a``, ``b``
piecewise linear in ``p`` between the knots (constant beyond them). It scales each component's covariance by
``k^2`` per future sample (``diag(k) C diag(k)``) and enters nothing else: not the intent likelihood, not the
conditioning, not the phase; so widening the bands cannot cost intent accuracy or change the mean.

The default (no knots) is the identity: :func:`inflate` returns the distribution object itself.
"""

from __future__ import annotations

import math
import numbers

import torch
from torch import Tensor
from torch.distributions import Distribution, LowRankMultivariateNormal, MixtureSameFamily, MultivariateNormal

__all__ = ["check_bands", "band_factor", "inflate", "is_identity"]


def is_identity(knots) -> bool:
    """No knots: the forecast is the conditioned model's own."""
    return not knots


def check_bands(knots, scale, growth, where: str = "OnlineConfig") -> None:
    """Raise ``ValueError`` naming ``where`` and the field unless the band parameter is usable: the three of the
    same length, knots strictly increasing in [0, 1], scales finite > 0, growths finite >= 0."""
    values = {"band_knots": knots, "band_scale": scale, "band_growth": growth}
    for name, v in values.items():
        if isinstance(v, (str, bytes)) or not hasattr(v, "__len__"):
            raise ValueError(f"{where}.{name} must be a sequence of numbers, got {v!r}")
        for x in v:
            if isinstance(x, bool) or not isinstance(x, numbers.Real) or not math.isfinite(float(x)):
                raise ValueError(f"{where}.{name} must hold finite numbers, got {list(v)!r}")
    n = len(knots)
    if len(scale) != n or len(growth) != n:
        raise ValueError(f"{where}: band_knots, band_scale and band_growth must have the same length, got "
                         f"{n}, {len(scale)} and {len(growth)}")
    k = [float(x) for x in knots]
    if any(not 0.0 <= x <= 1.0 for x in k) or any(b <= a for a, b in zip(k, k[1:])):
        raise ValueError(f"{where}.band_knots must be strictly increasing progress values in [0, 1], got {k!r}")
    if any(float(x) <= 0 for x in scale):
        raise ValueError(f"{where}.band_scale must be > 0 (a standard-deviation multiplier), got {list(scale)!r}")
    if any(float(x) < 0 for x in growth):
        raise ValueError(f"{where}.band_growth must be >= 0 (per second ahead), got {list(growth)!r}")


def _interp(knots: Tensor, values: Tensor, p: Tensor) -> Tensor:
    """Piecewise-linear interpolation of ``values`` at ``knots``, constant outside."""
    if knots.numel() == 1:
        return values[0].expand_as(p)
    p = p.clamp(float(knots[0]), float(knots[-1]))
    i = (torch.searchsorted(knots, p.contiguous(), right=True) - 1).clamp(0, knots.numel() - 2)
    k0, k1 = knots[i], knots[i + 1]
    w = (p - k0) / (k1 - k0)
    return values[i] + w * (values[i + 1] - values[i])


def band_factor(knots, scale, growth, progress: Tensor, ahead: Tensor) -> Tensor:
    """The standard-deviation multiplier ``a(p) (1 + b(p) tau)`` of every future sample.

    Args:
        knots, scale, growth: the band parameter (see the module docstring); empty: all ones.
        progress: the selected model's progress when the forecast is made.
        ahead: seconds after the last sample of each future sample.

    Shape:
        progress (*B,), ahead (*B, T) -> (*B, T).
    """
    ahead = torch.as_tensor(ahead)
    if is_identity(knots):
        return torch.ones_like(ahead)
    f = dict(dtype=ahead.dtype, device=ahead.device)
    k, a, b = (torch.as_tensor([float(x) for x in v], **f) for v in (knots, scale, growth))
    p = torch.as_tensor(progress, **f)
    return _interp(k, a, p)[..., None] * (1.0 + _interp(k, b, p)[..., None] * ahead.clamp_min(0.0))


def inflate(dist: Distribution, factor: Tensor, n_joints: int) -> Distribution:
    """``dist`` (over time-major flattened ``(T*D,)`` trajectories) with every component's covariance
    ``diag(k) C diag(k)``, ``k`` the per-sample ``factor`` repeated over the ``D`` joints; a mixture keeps its
    weights and component means (each component widens, the spread between them stays).

    Shape:
        factor (*B, T) broadcast against the distribution's batch (a mixture's: (*B, K)) -> same event (T*D,).
    """
    if isinstance(dist, MixtureSameFamily):
        inner = inflate(dist.component_distribution, factor.unsqueeze(-2), n_joints)
        return MixtureSameFamily(dist.mixture_distribution, inner, validate_args=False)
    k = factor.repeat_interleave(n_joints, -1)  # (*, T*D), time-major like the event
    if isinstance(dist, LowRankMultivariateNormal):
        return LowRankMultivariateNormal(dist.loc, dist.cov_factor * k[..., None], dist.cov_diag * k * k,
                                         validate_args=False)
    if isinstance(dist, MultivariateNormal):
        return MultivariateNormal(dist.loc, scale_tril=dist.scale_tril * k[..., None], validate_args=False)
    raise TypeError(f"inflate: unsupported forecast distribution {type(dist).__name__}")
