"""One step of streams inside a motion with the phase belief, whole (:func:`torchmotion.online.motion._advance_belief`
and the predictor's record / end test / output around it), for a few streams each with a valid sample.

Per stream: the sample into the ring buffer; the belief's update, moments and evidence; the intent; each model's
phase; the Kalman conditioning at every 5 % mark crossed; the end test; the forecast ``horizon`` ahead. The
stages are the kernels of :mod:`torchmotion.native.belief` and :mod:`torchmotion.native.conditioning`; this loop
holds what the torch step does between them, with its clamps and roundings (``round`` half to even as
``torch.round``, integer ``%`` as ``torch.remainder``).
"""

from __future__ import annotations

import math

import numpy as np

from torchmotion.native._jit import njit
from torchmotion.native.belief import belief_moments_row, belief_update_row
from torchmotion.native.conditioning import condition_one, interp_basis_row

#: status codes of :func:`motion_step`: done; a stream is idle; a sample is not valid (NaN/inf or beyond the limit);
#: an innovation covariance is not positive definite without jitter
OK, IDLE, INVALID_SAMPLE, NOT_POSITIVE_DEFINITE = 0, 1, 2, 3


@njit
def motion_step(y, limit, active, clock, count, buffer, buffer_clock, onset, onset_clock, speed, variance, log_post, mu, Sigma,
                n_cond, nis, origin, log_belief,
                rate, grid_origin, grid_speed, phase_rate, belief_table, obs_weight, log_prior, duration, hb,
                grid_size, noise, rho_sq, cond_every, n_conditioning, end_phase, max_duration, horizon):
    """The in-motion step of ``B`` streams (every one inside a motion, every sample valid: else status ``IDLE`` or
    ``INVALID_SAMPLE``, before any work).

    Returns ``(status, conditioned, any_ended, state, output)``, tuples of new arrays (the inputs are not modified): ``state``
    = ``(clock, count, buffer, buffer_clock, speed, variance, log_post, selected, mu, Sigma, n_cond, nis, origin,
    log_belief)`` (``mu, Sigma, n_cond, nis`` copies of the inputs unless ``conditioned``), ``output`` =
    ``(phase, ended, timed_out, mean, std, nis_selected, motion_start, onset, detected, valid)``; a status other
    than ``OK`` means the torch step must run instead (the results are then meaningless).

    Shape:
        y: (B, D); clock, count: (B,) int64; buffer: (B, C, D); buffer_clock: (B, C) int32; onset, onset_clock:
        (B,) float64; speed, variance, log_post, nis, origin: (B, M); n_cond: (B, M) int64; mu: (B, M, m);
        Sigma: (B, M, m, m); log_belief: (B, M, G); the tables as the predictor's.
    """
    B, D = y.shape
    M = speed.shape[1]
    C = buffer.shape[1]
    m = mu.shape[2]
    status = OK
    for s_ in range(B):
        if not active[s_]:
            status = IDLE
        for d in range(D):
            if not abs(y[s_, d]) <= limit:  # (NaN compares False)
                status = INVALID_SAMPLE
    n_run = B if status == OK else 0  # (else nothing runs: one return type)
    conditioned = False
    o_clock = clock + 1
    o_count = count + 1
    o_buffer = buffer.copy()
    o_buffer_clock = buffer_clock.copy()
    o_speed = np.empty_like(speed)
    o_variance = np.empty_like(variance)
    o_log_post = np.empty_like(log_post)
    o_selected = np.empty(B, np.int64)
    o_mu = mu.copy()
    o_Sigma = Sigma.copy()
    o_n_cond = n_cond.copy()
    o_nis = nis.copy()
    o_origin = np.empty_like(origin)
    o_log_belief = np.empty_like(log_belief)
    o_phase = np.empty_like(speed)
    o_ended = np.zeros(B, np.bool_)
    o_timed_out = np.zeros(B, np.bool_)
    o_mean = np.empty_like(y)
    o_std = np.empty_like(y)
    o_nis_sel = np.empty(B, nis.dtype)
    o_start = np.empty(B, np.float64)
    o_onset = np.empty(B, np.int64)
    evidence = np.empty(M, np.float64)
    H = np.empty((D, m), np.float64)
    bb = np.empty(D, np.float64)
    HP = np.empty((D, m), np.float64)
    S = np.empty((D, D), np.float64)
    X = np.empty((D, m + 1), np.float64)
    for s_ in range(n_run):
        # the ring buffer (the sample's count index, its input index)
        slot = count[s_] % C
        for d in range(D):
            o_buffer[s_, slot, d] = y[s_, d]
        o_buffer_clock[s_, slot] = clock[s_]
        elapsed = max((clock[s_] - onset_clock[s_]) / rate, 0.0)
        # the belief, its moments and evidence; the intent
        belief_update_row(log_belief[s_], y[s_], elapsed * rate, grid_origin, phase_rate, belief_table, obs_weight,
                          o_log_belief[s_])
        belief_moments_row(o_log_belief[s_], grid_origin, grid_speed, o_origin[s_], o_speed[s_], o_variance[s_],
                           evidence)
        top = -np.inf
        for a in range(M):
            evidence[a] += log_prior[a]
            top = max(top, evidence[a])
        total = 0.0
        for a in range(M):
            total += math.exp(evidence[a] - top)
        norm = top + math.log(total)
        sel = 0
        for a in range(M):
            o_log_post[s_, a] = evidence[a] - norm
            if o_log_post[s_, a] > o_log_post[s_, sel]:
                sel = a
        o_selected[s_] = sel
        # every model's phase, and its conditioning at each 5 % mark it crossed
        last = float(o_count[s_] - 1)
        for a in range(M):
            v = o_speed[s_, a]
            e_model = max(elapsed - o_origin[s_, a] / rate, 0.0)
            phase = min(max(v * e_model / duration[a], 0.0), 1.0)
            o_phase[s_, a] = phase
            k_target = min(int(math.floor(phase / cond_every + 1e-9)), n_conditioning)
            if o_n_cond[s_, a] >= k_target:
                continue
            onset_v = onset[s_] + o_origin[s_, a]
            origin_clock = onset_clock[s_] + o_origin[s_, a]
            first = max(math.ceil(onset_v), last - C + 1)
            speed_v = max(v, 1e-6)
            while o_n_cond[s_, a] < k_target:
                t_k = (o_n_cond[s_, a] + 1) * cond_every * duration[a] / speed_v
                at = min(max(onset_v + min(t_k * rate, 1e9), first), last)
                k_slot = int(np.rint(at)) % C
                t_obs = max((o_buffer_clock[s_, k_slot] - origin_clock) / rate, 0.0)
                s_k = min(max(v * t_obs / duration[a], 0.0), 1.0)
                interp_basis_row(hb, grid_size, a, s_k, H, bb)
                nis_k, ok = condition_one(o_mu[s_, a], o_Sigma[s_, a], H, bb, noise[a], o_buffer[s_, k_slot], rho_sq,
                                          o_mu[s_, a], o_Sigma[s_, a], HP, S, X)
                conditioned = True
                if not ok:
                    status = NOT_POSITIVE_DEFINITE
                o_nis[s_, a] = nis_k
                o_n_cond[s_, a] += 1
        # the end test (the selected model's phase at its end, or the timeout)
        timeout = elapsed > max_duration[sel]
        o_ended[s_] = o_phase[s_, sel] >= end_phase - 1e-6 or timeout
        o_timed_out[s_] = o_ended[s_] and timeout
        # the forecast of the selected model, horizon seconds ahead of its own clock
        origin_sel = o_origin[s_, sel]
        o_start[s_] = onset_clock[s_] + origin_sel
        e_sel = max(elapsed - origin_sel / rate, 0.0)
        s_f = o_speed[s_, sel] * (e_sel + horizon) / duration[sel]
        interp_basis_row(hb, grid_size, sel, s_f, H, bb)
        for d in range(D):
            mean = bb[d]
            quad = 0.0
            for i in range(m):
                mean += H[d, i] * o_mu[s_, sel, i]
                row = 0.0
                for j in range(m):
                    row += H[d, j] * o_Sigma[s_, sel, j, i]
                quad += row * H[d, i]
            o_mean[s_, d] = mean
            o_std[s_, d] = math.sqrt(max(quad + noise[sel, d], 0.0))
        o_nis_sel[s_] = o_nis[s_, sel]
        o_onset[s_] = int(np.rint(onset_clock[s_]))
    state = (o_clock, o_count, o_buffer, o_buffer_clock, o_speed, o_variance, o_log_post, o_selected, o_mu, o_Sigma,
             o_n_cond, o_nis, o_origin, o_log_belief)
    output = (o_phase, o_ended, o_timed_out, o_mean, o_std, o_nis_sel, o_start, o_onset, np.zeros(B, np.bool_),
              np.ones(B, np.bool_))
    return status, conditioned, bool(o_ended.any()), state, output
