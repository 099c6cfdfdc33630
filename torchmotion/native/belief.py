"""The phase belief's per-sample update, moments and evidence (:mod:`torchmotion.functional.phase_belief`) for one
(stream, sample) at a time: loops over the models and grid points, no temporaries.

The same formulas as the torch functions, in the same order where the order changes the rounding (the softmax and
the logsumexp subtract the maximum first); sums over the grid run left to right, so results agree with torch to
round-off (float64: ~1e-12 relative), not bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from torchmotion.native._jit import njit

_LOG_2PI = math.log(2.0 * math.pi)


#: grid points whose log-weight lies this far below their model's largest are left out of the belief's sums: their
#: weights, below e^-40 = 4e-18 of the largest each, change no sum over the G points by more than G 4e-18 relative
#: (3e-15 at the default G = 754), far below the 1e-10 the native step is held to, and most points are that far
#: once a motion has run a while (60 % after 10 samples, 85 % near its end): the step's exps, its largest cost, drop
NEGLIGIBLE = -40.0


def phase_rate(speed, duration_samples):
    """The phase per sample of every grid point of every model, ``speed / duration_samples`` (M, G), as
    :func:`~torchmotion.functional.phase_belief.belief_phase` computes it (the same division: in float64 the same
    values; the predictor makes it in float64 for float32 models too, the kernels computing in float64); a constant
    of the database, made once (numpy or torch arrays)."""
    return speed[None, :] / duration_samples[:, None]


@njit
def _quadratic(table, a, x, y, N, D):
    """``sum_d (y_d - m_d)^2 / var_d + log var_d`` of model ``a``'s :func:`marginal_table` row interpolated at grid
    coordinate ``x`` (``s (N - 1)``), the per-sample part of the belief's log-likelihood."""
    i0 = min(int(x), N - 2)
    w = x - i0
    acc = 0.0
    for d in range(D):
        mean = table[a, i0, d] + w * table[a, i0, 3 * D + d]
        prec = table[a, i0, D + d] + w * table[a, i0, 4 * D + d]
        log_var = table[a, i0, 2 * D + d] + w * table[a, i0, 5 * D + d]
        e = y[d] - mean
        acc += e * e * prec + log_var
    return acc


@njit
def belief_update_row(log_belief, y, t, origin, rate, table, obs_weight, out):
    """:func:`~torchmotion.functional.phase_belief.belief_update` of one stream: ``out = log_belief + obs_weight ll``.

    Shape:
        log_belief, out: (M, G); y: (D,); t: scalar samples after the reference; origin: (G,); rate:
        :func:`phase_rate` (M, G); table: (M, N, 6 D).
    """
    M, G = log_belief.shape
    N = table.shape[1]
    D = y.shape[0]
    const = D * _LOG_2PI
    grid_x = np.empty(G)
    for a in range(M):
        # every point's table coordinate first, in a loop of its own, then the gathers (measured 24 -> 17.5 us at
        # the default 3 x 754 points; the same values)
        for g in range(G):
            s = rate[a, g] * (t - origin[g])
            grid_x[g] = min(max(s, 0.0), 1.0) * (N - 1)
        for g in range(G):
            acc = _quadratic(table, a, grid_x[g], y, N, D)
            out[a, g] = log_belief[a, g] + obs_weight * (-0.5 * (acc + const))


@njit
def belief_moments_row(log_belief, origin, speed, out_origin, out_speed, out_variance, out_evidence):
    """:func:`~torchmotion.functional.phase_belief.belief_moments` and :func:`belief_evidence` of one stream.

    Shape:
        log_belief: (M, G); origin, speed: (G,) -> out_origin, out_speed, out_variance, out_evidence: (M,).
    """
    M, G = log_belief.shape
    for a in range(M):
        top = -np.inf
        for g in range(G):
            if log_belief[a, g] > top:
                top = log_belief[a, g]
        if not math.isfinite(top):  # every weight -inf (or a NaN): torch's softmax gives NaN, so do we
            out_origin[a] = out_speed[a] = out_variance[a] = math.nan
            out_evidence[a] = top if top == -np.inf else math.nan
            continue
        total = 0.0
        so = 0.0
        sv = 0.0
        svv = 0.0
        for g in range(G):
            z = log_belief[a, g] - top
            if z < NEGLIGIBLE:
                continue
            e = math.exp(z)
            total += e
            so += e * origin[g]
            sv += e * speed[g]
            svv += e * (speed[g] * speed[g])
        mean_v = sv / total
        out_origin[a] = so / total
        out_speed[a] = mean_v
        out_variance[a] = max(svv / total - mean_v * mean_v, 0.0)
        out_evidence[a] = top + math.log(total)


@njit
def belief_log_weights_row(obs, t, keep, origin, rate, log_prior, table, obs_weight, out):
    """:func:`~torchmotion.functional.phase_belief.belief_log_weights` of one stream's prefix of ``L`` samples.

    Shape:
        obs: (L, D); t, keep: (L,) (keep 1.0 / 0.0 or bool); rate: :func:`phase_rate` (M, G); log_prior: (G,) ->
        out: (M, G).
    """
    M, G = out.shape
    L = obs.shape[0]
    N = table.shape[1]
    D = obs.shape[1]
    const = D * _LOG_2PI
    for a in range(M):
        for g in range(G):
            total = 0.0
            for i in range(L):
                if not keep[i]:
                    continue
                s = rate[a, g] * (t[i] - origin[g])
                acc = _quadratic(table, a, min(max(s, 0.0), 1.0) * (N - 1), obs[i], N, D)
                total += -0.5 * (acc + const)
            out[a, g] = log_prior[g] + obs_weight * total


@njit
def prefix_belief(obs, t, keep, origin, speed, rate, log_prior, table, obs_weight):
    """The belief a detection starts, for ``b`` streams: :func:`belief_log_weights_row` of each prefix and its
    :func:`belief_moments_row` (the predictor's ``_initial_belief``).

    Returns:
        ``(log_belief (b, M, G), origin (b, M), speed (b, M), variance (b, M))`` in the dtype of ``obs``.

    Shape:
        obs: (b, L, D); t, keep: (b, L); origin, speed, log_prior: (G,); rate: (M, G); table: (M, N, 6 D).
    """
    b = obs.shape[0]
    M, G = rate.shape
    log_belief = np.empty((b, M, G), obs.dtype)
    o_origin = np.empty((b, M), obs.dtype)
    o_speed = np.empty((b, M), obs.dtype)
    o_variance = np.empty((b, M), obs.dtype)
    evidence = np.empty(M, obs.dtype)
    for i in range(b):
        belief_log_weights_row(obs[i], t[i], keep[i], origin, rate, log_prior, table, obs_weight, log_belief[i])
        belief_moments_row(log_belief[i], origin, speed, o_origin[i], o_speed[i], o_variance[i], evidence)
    return log_belief, o_origin, o_speed, o_variance
