"""A grid belief over each motion's time origin and phase speed, hence its phase (issue 16).

Per (stream, model) the belief is a set of log-weights over a fixed grid of ``G`` points ``(o_g, v_g)``: the motion
started ``o_g`` samples after a reference sample (the detected onset; ``o_g < 0``: before it) and runs at phase speed
``v_g``, so the sample taken ``t`` samples after the reference is at phase

.. math::

    s_g(t) = \\operatorname{clip}\\big(v_g (t - o_g) / (T_{nom} \\cdot rate), 0, 1\\big)

(before its origin a motion rests at its first posture, after its end at its last). Each observation ``y`` adds
its Gaussian log-likelihood under the model's marginal at that phase, one joint at a time,
``sum_d log N(y_d; m_d(s), var_d(s))`` with ``var_d(s) = (H Sigma_x H^T)_dd + noise_d`` (eq. 4's diagonal), weighted
by ``obs_weight`` (a temperature: consecutive samples of one motion are far from independent given the phase, so
their evidence is counted at a fraction of its face value). The log-weights start at the grid's log-prior
(the speed ``N(v0, P0)``, the origin uniform). Everything is log space, batched over streams and models, and
differentiable in the observations and the tables.

:func:`belief_log_weights` computes the belief from scratch on a whole prefix (what a detection initialises);
:func:`belief_update` adds one sample (its sum over a prefix is the former, exactly);
:func:`belief_evidence` is each model's log-evidence (logsumexp over its grid), the intent's input;
:func:`belief_moments` the posterior mean origin and speed and the speed's variance.

The marginal tables are sampled at ``N`` phases ``k / (N - 1)`` and interpolated linearly.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

__all__ = ["BeliefGrid", "belief_grid", "belief_phase", "belief_log_likelihood", "belief_log_weights",
           "belief_update", "belief_evidence", "belief_moments", "marginal_table", "belief_marginal_log_likelihood"]

_LOG_2PI = math.log(2.0 * math.pi)


class BeliefGrid(NamedTuple):
    """The grid points ``(origin (G,) in samples from the reference, speed (G,))`` and their log-prior (G,)
    (normalised: ``logsumexp = 0``)."""

    origin: Tensor
    speed: Tensor
    log_prior: Tensor


def belief_grid(origin_min: float = -40.0, origin_max: float = 10.0, origin_step: float = 2.0,
                speed_min: float = 0.7, speed_max: float = 1.4, n_speed: int = 29, speed_mean: float = 1.0,
                speed_variance: float = 0.0038691, dtype: torch.dtype | None = None,
                device=None) -> BeliefGrid:
    """The product grid of origins ``origin_min, origin_min + origin_step, ... <= origin_max`` and ``n_speed``
    speeds evenly in ``[speed_min, speed_max]``, with the speed's prior ``N(speed_mean, speed_variance)`` and
    a uniform origin.

    Shape:
        -> three (G,), G = n_origin * n_speed (origin-major).
    """
    if not origin_step > 0 or origin_max < origin_min:
        raise ValueError(f"belief_grid: need origin_step > 0 and origin_max >= origin_min, got {origin_min}, "
                         f"{origin_max}, {origin_step}")
    if not 0 < speed_min <= speed_max or int(n_speed) < 1 or not speed_variance > 0:
        raise ValueError(f"belief_grid: need 0 < speed_min <= speed_max, n_speed >= 1, speed_variance > 0; got "
                         f"{speed_min}, {speed_max}, {n_speed}, {speed_variance}")
    dtype = dtype or torch.get_default_dtype()
    n_origin = int(math.floor((origin_max - origin_min) / origin_step + 1e-9)) + 1
    origins = origin_min + origin_step * torch.arange(n_origin, dtype=dtype, device=device)
    speeds = torch.linspace(speed_min, speed_max, int(n_speed), dtype=dtype, device=device)
    origin, speed = (x.reshape(-1) for x in torch.meshgrid(origins, speeds, indexing="ij"))
    log_prior = -0.5 * (speed - speed_mean) ** 2 / speed_variance
    return BeliefGrid(origin, speed, log_prior - torch.logsumexp(log_prior, 0))


def marginal_table(mean: Tensor, var: Tensor) -> Tensor:
    """The interpolation table of :func:`belief_log_likelihood` from each model's marginal mean and variance per
    joint at ``N`` phases ``k / (N - 1)``: ``[m | 1/var | log var]`` and the slopes to the next row.

    Shape:
        mean, var: (M, N, D) -> (M, N, 6 D).
    """
    values = torch.cat([mean, var.reciprocal(), var.log()], -1)
    slope = torch.cat([values[:, 1:] - values[:, :-1], torch.zeros_like(values[:, :1])], 1)
    return torch.cat([values, slope], -1)


def belief_phase(t: Tensor, origin: Tensor, speed: Tensor, duration_samples: Tensor) -> Tensor:
    """Phase of every grid point of every model at ``t`` samples after the reference, in ``[0, 1]``.

    Shape:
        t: (*B,) or (*B, L); origin, speed: (G,); duration_samples: (M,) -> (*B, M, G) or (*B, L, M, G).
    """
    rate = speed / duration_samples[:, None]  # phase per sample (M, G)
    return (rate * (t[..., None, None] - origin)).clamp(0.0, 1.0)


def belief_log_likelihood(y: Tensor, t: Tensor, origin: Tensor, speed: Tensor, duration_samples: Tensor,
                          table: Tensor) -> Tensor:
    """``sum_d log N(y_d; m_d(s), var_d(s))`` of each sample at each grid point's phase for each model.

    Args:
        y: samples. t: their time after the reference, in samples. origin, speed: the grid.
        duration_samples: ``T_nom * rate`` per model. table: :func:`marginal_table`.

    Shape:
        y: (*B, D); t: (*B,) -> (*B, M, G).
    """
    rows = t.numel()
    if rows > _CHUNK_ROWS:
        # Its temporaries are (rows, M, G, 6 D): 108 MB at 1,000 streams, far beyond the caches. Chunks of rows keep
        # them cache-sized (1.7x faster at 1,000 streams, one thread) and, every operation being per row, give
        # the same values (on this machine bit for bit).
        lead = t.shape
        y, t = y.reshape(rows, y.shape[-1]), t.reshape(rows)
        out = torch.cat([_log_likelihood(y[i:i + _CHUNK_ROWS], t[i:i + _CHUNK_ROWS], origin, speed, duration_samples,
                                         table) for i in range(0, rows, _CHUNK_ROWS)])
        return out.reshape(*lead, *out.shape[-2:])
    return _log_likelihood(y, t, origin, speed, duration_samples, table)


#: rows (samples of streams) of :func:`belief_log_likelihood` computed at a time
_CHUNK_ROWS = 32


def _log_likelihood(y: Tensor, t: Tensor, origin: Tensor, speed: Tensor, duration_samples: Tensor,
                    table: Tensor) -> Tensor:
    M, N, F = table.shape
    D = F // 6
    s = belief_phase(t, origin, speed, duration_samples)  # (*B, M, G)
    x = s * (N - 1)
    i0 = x.detach().long().clamp_(max=N - 2)
    rows = torch.nn.functional.embedding(i0 + N * torch.arange(M, device=i0.device)[:, None],
                                         table.reshape(M * N, F))  # (*B, M, G, 6D)
    at = torch.addcmul(rows[..., : 3 * D], (x - i0).unsqueeze(-1), rows[..., 3 * D :])
    mean, precision, log_var = at[..., :D], at[..., D : 2 * D], at[..., 2 * D :]
    e = y[..., None, None, :] - mean
    return -0.5 * ((e * e * precision + log_var).sum(-1) + D * _LOG_2PI)


def belief_log_weights(obs: Tensor, t: Tensor, keep: Tensor, grid: BeliefGrid, duration_samples: Tensor,
                       table: Tensor, obs_weight: float | Tensor = 1.0) -> Tensor:
    """The unnormalised log-posterior of every grid point from scratch: its log-prior plus ``obs_weight`` times
    the log-likelihood of every kept sample of the prefix.

    Shape:
        obs: (*B, L, D); t, keep: (*B, L) -> (*B, M, G).
    """
    ll = belief_log_likelihood(obs, t, grid.origin, grid.speed, duration_samples, table)  # (*B, L, M, G)
    ll = ll * keep.to(ll.dtype)[..., None, None]
    return grid.log_prior + obs_weight * ll.sum(-3)


def belief_update(log_weights: Tensor, y: Tensor, t: Tensor, grid: BeliefGrid, duration_samples: Tensor,
                  table: Tensor, obs_weight: float | Tensor = 1.0) -> Tensor:
    """The belief after one more sample ``y`` taken ``t`` samples after the reference.

    Shape:
        log_weights: (*B, M, G); y: (*B, D); t: (*B,) -> (*B, M, G).
    """
    ll = belief_log_likelihood(y, t, grid.origin, grid.speed, duration_samples, table)
    # (a tensor weight, being tuned: addcmul, the same one fused multiply-add as add's alpha)
    return torch.add(log_weights, ll, alpha=obs_weight) if isinstance(obs_weight, (int, float)) \
        else torch.addcmul(log_weights, obs_weight, ll)


def belief_evidence(log_weights: Tensor) -> Tensor:
    """Each model's log-evidence ``logsumexp_g`` of its log-weights (the grid's prior is inside them).

    Shape:
        (*B, M, G) -> (*B, M).
    """
    return torch.logsumexp(log_weights, -1)


def belief_moments(log_weights: Tensor, grid: BeliefGrid) -> tuple[Tensor, Tensor, Tensor]:
    """Posterior mean origin, mean speed and speed variance of every model.

    Shape:
        log_weights: (*B, M, G) -> three (*B, M).
    """
    w = torch.softmax(log_weights, -1)
    origin = w @ grid.origin
    speed = w @ grid.speed
    variance = (w @ (grid.speed * grid.speed) - speed * speed).clamp_min(0.0)
    return origin, speed, variance


def belief_marginal_log_likelihood(obs: Tensor, t: Tensor, keep: Tensor, origin: Tensor, speed: Tensor,
                                   duration_samples: Tensor, factor: Tensor, noise_rsqrt: Tensor,
                                   log_norm: Tensor) -> Tensor:
    """``log p(y_obs | a, o, v)``: eq. 4's joint density (latent correlations kept, not one joint and one sample
    at a time) of the kept samples at the phases of the candidate ``(o, v)`` points of each model.

    The intent's evidence: consecutive samples of one demonstration share its latent variables, so only the joint
    density weighs a consistent deviation (a taller subject, another posture) once; the per-sample belief locates
    the phase, this scores the candidates it proposes.

    Args:
        obs: samples. t: their time after the reference (samples). keep: which samples count (1.0 / 0.0).
        origin, speed: ``K`` candidate points per model. duration_samples: ``T_nom * rate`` (M,).
        factor: ``R^-1/2 [H L | -m]`` at phases ``k / (N - 1)`` (``Sigma_x = L L^T``), as the predictor's tables.
        noise_rsqrt: ``R^-1/2`` per joint (M, D). log_norm: ``sum(log noise) + D log 2 pi`` (M,).

    Shape:
        obs: (*B, L, D); t, keep: (*B, L); origin, speed: (*B, M, K); factor: (M, N, D, m + 1) -> (*B, M, K).
    """
    from torchmotion.functional.intent import factor_log_prob

    M, N, D, m1 = factor.shape
    s = (speed / duration_samples[:, None]).unsqueeze(-1) * (t[..., None, None, :] - origin.unsqueeze(-1))
    x = s.clamp(0.0, 1.0) * (N - 1)  # (*B, M, K, L)
    i0 = x.detach().long().clamp_(max=N - 2)
    rows = i0 + N * torch.arange(M, device=i0.device)[:, None, None]
    flat = factor.reshape(M * N, D * m1)
    f0 = torch.nn.functional.embedding(rows, flat)
    f1 = torch.nn.functional.embedding(rows + 1, flat)
    A = torch.lerp(f0, f1, (x - i0).unsqueeze(-1)).unflatten(-1, (D, m1))  # (*B, M, K, L, D, m + 1)
    keepf = keep.to(A.dtype)[..., None, None, :]  # (*B, 1, 1, L)
    y_white = obs[..., None, None, :, :] * noise_rsqrt[:, None, None, :]  # (*B, M, 1, L, D)
    A = torch.cat([A[..., :-1], (A[..., -1] + y_white).unsqueeze(-1)], -1) * keepf[..., None, None]
    return factor_log_prob(A, keepf.sum(-1), log_norm[:, None])
