"""The tuning objective: the online pipeline unrolled over an observed prefix, scored on the true future.

One *episode* is a demonstration cut at a progress point: the observed prefix ``y`` (from the onset on) and the
future ``y_future`` that the framework must predict. For every model of the database at once this runs

1. the phase-speed IEKF (DESIGN.md 4, III-C) over every observed sample, iterations unrolled so that gradients
   reach ``Q``, ``P0`` and the ``R`` scale;
2. intent (III-D): the prior model's log-density of at most 30 observations spread evenly over the prefix, at the
   phases given by the estimated speed, then the posterior with the database priors;
3. conditioning (III-E): a Kalman update of ``(mu_x, Sigma_x)`` at every observation where the estimated phase
   crosses a multiple of 5 %, each after a process-noise step ``rho_cond^2 I_m``;
4. prediction: the conditioned model at the phases of the future samples.

The loss is the negative log predictive density (NLPD) of the true future under the posterior mixture of the
conditioned models (per future sample and joint), plus ``weight x`` the cross-entropy of the intent posterior.

Simplification against the streaming predictor, stated once: the 5 % crossings and the intent phases use the speed
estimated at the end of the prefix rather than the running estimate; both are the same at the last sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import torch

from torchmotion.functional.conditioning import condition
from torchmotion.functional.gaussian import linear_gaussian_log_prob, psd_safe_cholesky
from torchmotion.functional.phase_filter import iekf_phase_update

__all__ = ["Episode", "EpisodeResult", "StackedLike", "run_episode", "iekf_unrolled"]

_LOG_2PI = math.log(2 * math.pi)


class StackedLike(Protocol):
    """What the objective needs from :meth:`torchmotion.models.MotionDatabase.stacked` (CONTRACTS.md)."""

    prior_mean: torch.Tensor  # (M, m)
    prior_covariance: torch.Tensor  # (M, m, m)
    noise_covariance: torch.Tensor  # (M, D)
    duration: torch.Tensor  # (M,)
    sigma_avg: torch.Tensor  # (M,)

    def basis(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...
    def mean(self, s: torch.Tensor) -> torch.Tensor: ...
    def mean_derivative(self, s: torch.Tensor) -> torch.Tensor: ...


@dataclass
class Episode:
    """A padded batch of (observed prefix, future) pairs, times in seconds since the onset.

    Shape:
        y: (B, T, D); t: (B, T); mask: (B, T) bool, False on padding and before the onset;
        y_future: (B, F, D); t_future: (B, F); future_mask: (B, F) bool; label: (B,) model index.
        progress: (B,) observed fraction of the demonstration.
        lead: (B, L, D) samples just before the labelled onset (right-aligned), for the soft-DTW onset;
        lead_mask: (B, L) bool, False on the left padding.
    """

    y: torch.Tensor
    t: torch.Tensor
    mask: torch.Tensor
    y_future: torch.Tensor
    t_future: torch.Tensor
    future_mask: torch.Tensor
    label: torch.Tensor
    progress: torch.Tensor
    lead: torch.Tensor | None = None
    lead_mask: torch.Tensor | None = None


@dataclass
class EpisodeResult:
    """Per-episode outputs. Shape: every field (B,) except ``speed``/``log_posterior`` (B, M),
    ``mean``/``std`` (B, F, D) (the selected model's prediction)."""

    nlpd: torch.Tensor
    cross_entropy: torch.Tensor
    correct: torch.Tensor
    rmse: torch.Tensor
    speed: torch.Tensor
    log_posterior: torch.Tensor
    mean: torch.Tensor
    std: torch.Tensor
    onset_shift: torch.Tensor | None = None


def iekf_unrolled(models: StackedLike, y: torch.Tensor, t: torch.Tensor, mask: torch.Tensor, q: torch.Tensor,
                  p0: torch.Tensor, r_scale: torch.Tensor, iterations: int = 3) -> tuple[torch.Tensor, torch.Tensor]:
    """Phase-speed IEKF of every model over every observed sample (DESIGN.md 4, III-C), unrolled.

    Each sample is one :func:`torchmotion.functional.phase_filter.iekf_phase_update` (constrained gain, Joseph
    form) with ``R = r_scale * sigma_avg^2 I``, capped at ``iterations`` iterations so the graph stays small;
    samples that are padding or at the onset (``t = 0``, no information on the speed) leave the state as it is.

    Returns:
        (v, P): speed estimate and its variance after the last observed sample.

    Shape:
        y: (B, T, D); t: (B, T) or per model (B, M, T); mask: (B, T); returns (B, M), (B, M).
    """
    B, T, _ = y.shape
    t = t[:, None, :] if t.dim() == 2 else t  # (B, 1 or M, T)
    M = models.duration.shape[0]
    dtype = y.dtype
    t_nom = models.duration.to(dtype)
    r = (r_scale * models.sigma_avg.square()).to(dtype)  # (M,)

    def mean_fn(s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        s = s.clamp(0.0, 1.0)[..., None]
        return models.mean(s)[..., 0, :], models.mean_derivative(s)[..., 0, :]

    v = torch.ones(B, M, dtype=dtype)
    P = p0.to(dtype).expand(B, M)
    for n in range(T):
        valid = mask[:, n, None] & (t[..., n] > 0)  # (B, 1 or M)
        if not bool(valid.any()):
            continue
        elapsed = t[..., n].clamp_min(0.0).expand(B, M)
        out = iekf_phase_update(v, P, elapsed, y[:, n], mean_fn, t_nom, r, q.to(dtype), max_iter=iterations)
        v = torch.where(valid, out.speed, v)
        P = torch.where(valid, out.variance, P)
    return v, P


def soft_onset_shift(models: StackedLike, episode: Episode, gamma: torch.Tensor, rate: float, window: int = 30,
                     r1_fraction: float = 2.0 / 3.0, r2_fraction: float = 24.0 / 30.0) -> torch.Tensor:
    """Differentiable onset of every model by streaming soft-DTW (DESIGN.md 4, III-B), relative to the label.

    The lead-in and the first ``window`` observed samples stream through the per-start soft-DTW rows against each
    model's mean (sampled at ``rate`` over ``T_nom``); the expected start of the Gibbs distribution over admissible
    (start, end) cells (:func:`~torchmotion.functional.streaming_dtw.soft_streaming_dtw_onset`) minus the
    labelled onset is the shift. Where no admissible path exists the shift is 0.

    Returns:
        The shift in seconds. Shape: (B, M).
    """
    if episode.lead is None:
        raise ValueError("soft-DTW onset needs episodes with a lead-in (PairDataset(..., lead=...))")
    from torchmotion.functional.streaming_dtw import soft_streaming_dtw_onset, streaming_dtw_update

    dtype = episode.y.dtype
    M = models.duration.shape[0]
    lengths = torch.round(models.duration.to(torch.float64) * rate).long() + 1  # (M,)
    N = int(lengths.max())
    j = torch.arange(N)
    s = (j[None, :].to(dtype) / (lengths[:, None] - 1).to(dtype)).clamp(max=1.0)  # (M, N)
    reference = models.mean(s).to(dtype)  # (M, N, D)
    ref_mask = j[None, :] < lengths[:, None]
    B = episode.y.shape[0]
    X = min(window, episode.y.shape[1])
    stream = torch.cat([episode.lead.to(dtype), episode.y[:, :X]], 1)
    valid = torch.cat([episode.lead_mask, episode.mask[:, :X]], 1)
    rows = torch.full((B, M, window, N), 1e10, dtype=dtype)
    count = torch.zeros(B, dtype=torch.long)
    g = gamma.to(dtype)
    for k in range(stream.shape[1]):
        rows = streaming_dtw_update(rows, stream[:, k], reference, torch.remainder(count, window), ref_mask, g,
                                    valid[:, k])
        count = count + valid[:, k].long()
    match = soft_streaming_dtw_onset(rows, count, g, r1_fraction * window, r2_fraction * window)
    labelled = episode.lead_mask.sum(-1).to(dtype)  # count index of the first motion sample
    shift = torch.where(match.found, match.start - labelled[:, None], torch.zeros_like(match.start))
    return shift / rate


def _masked_log_prob(y: torch.Tensor, H: torch.Tensor, b: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor,
                     noise: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """Eq. 4 log-density of the kept samples only. Shape: y (*B, T, D), H (*B, T, D, m), keep (*B, T).

    A dropped sample gets ``H = 0`` and a zero residual, so it decouples from the others and adds exactly
    ``-(sum_d log noise_d + D log 2 pi) / 2``, which is added back.
    """
    k = keep.to(y.dtype)
    H = H * k[..., None, None]
    b = torch.where(keep[..., None], b, y)
    lp = linear_gaussian_log_prob(y, H, b, mu, sigma, noise)
    dropped = (1.0 - k).sum(-1)
    return lp + 0.5 * dropped * (noise.log().sum(-1) + y.shape[-1] * _LOG_2PI)


def _spread_indices(mask: torch.Tensor, count: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Up to ``count`` indices spread evenly over the True entries of each row. Shape: (B, T) -> (B, count) x2."""
    T = mask.shape[-1]
    order = torch.where(mask, torch.arange(T), T + torch.arange(T)).argsort(-1)  # valid indices first, in order
    n_valid = mask.sum(-1, keepdim=True)  # (B, 1)
    k = torch.arange(count)
    pos = torch.where(n_valid >= count, (k * (n_valid - 1).clamp_min(0)) // max(count - 1, 1), k)
    keep = pos < n_valid
    return order.gather(-1, pos.clamp_max(T - 1)), keep


def _crossings(s: torch.Tensor, mask: torch.Tensor, step: float, count: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices where ``s`` crosses a multiple of ``step`` (first ``count``). Shape: (B, M, T) -> (B, M, count) x2."""
    level = torch.floor(s / step + 1e-9)
    previous = torch.cat([torch.zeros_like(level[..., :1]), level[..., :-1]], -1)
    crossed = mask & (level > previous)
    T = s.shape[-1]
    order = torch.where(crossed, torch.arange(T), T + torch.arange(T)).argsort(-1)[..., :count]
    return order, crossed.gather(-1, order)


def run_episode(models: StackedLike, log_prior: torch.Tensor, episode: Episode, q: torch.Tensor, p0: torch.Tensor,
                r_scale: torch.Tensor, rho_cond: torch.Tensor, obs_noise_scale: torch.Tensor, *,
                iekf_iterations: int = 3, max_intent_obs: int = 30, conditioning_every: float = 0.05,
                gamma: torch.Tensor | None = None, rate: float | None = None, window: int = 30) -> EpisodeResult:
    """Unroll the pipeline over ``episode`` and score its future (see the module docstring).

    With ``gamma`` (and the sample ``rate`` of the episode), the onset of every model is the soft-DTW expected
    onset (:func:`soft_onset_shift`) instead of the labelled one, so gradients reach ``gamma`` too.

    Shape:
        log_prior: (M,); the scalars are 0-d tensors; see :class:`Episode` and :class:`EpisodeResult`.
    """
    y, t, mask = episode.y, episode.t, episode.mask
    dtype = y.dtype
    B, T, D = y.shape
    mu0 = models.prior_mean.to(dtype)  # (M, m)
    sigma0 = models.prior_covariance.to(dtype)  # (M, m, m)
    M, m = mu0.shape
    noise = models.noise_covariance.to(dtype) * obs_noise_scale.to(dtype)  # (M, D)
    t_nom = models.duration.to(dtype)

    shift = None
    t_model = t[:, None, :]  # (B, 1, T): the labelled onset for every model
    t_future = episode.t_future[:, None, :]
    if gamma is not None:
        if rate is None:
            raise ValueError("run_episode: the soft-DTW onset needs the episode's sample rate")
        shift = soft_onset_shift(models, episode, gamma, rate, window)  # (B, M) seconds
        t_model, t_future = t_model - shift[..., None], t_future - shift[..., None]
    v, _ = iekf_unrolled(models, y, t_model.expand(B, M, T), mask, q, p0, r_scale, iekf_iterations)
    phase = (v[..., None] * t_model / t_nom[:, None]).clamp(0.0, 1.0)  # (B, M, T)

    # Intent: the prior models at their own phases, at <= max_intent_obs observations.
    idx, keep = _spread_indices(mask, max_intent_obs)  # (B, K)
    s_int = phase.gather(-1, idx[:, None, :].expand(B, M, -1))
    H, b = models.basis(s_int)  # (B, M, K, D, m), (B, M, K, D)
    y_int = y.gather(1, idx[..., None].expand(-1, -1, D))[:, None]  # (B, 1, K, D)
    loglik = _masked_log_prob(y_int.expand_as(b), H, b, mu0, sigma0, noise, keep[:, None, :].expand(B, M, -1))
    log_post = torch.log_softmax(log_prior.to(dtype) + loglik, dim=-1)  # (B, M)

    # Conditioning every 5 % of progress: process-noise step then Kalman update (Joseph form), per crossing.
    n_cond = int(round(1.0 / conditioning_every)) + 1
    cidx, ckeep = _crossings(phase, mask[:, None, :].expand(B, M, T), conditioning_every, n_cond)
    Hc, bc = models.basis(phase.gather(-1, cidx))  # (B, M, C, D, m)
    y_c = y[:, None].expand(B, M, T, D).gather(2, cidx[..., None].expand(-1, -1, -1, D))
    mu = mu0.expand(B, M, m)
    sigma = sigma0.expand(B, M, m, m)
    rho2 = rho_cond.to(dtype).square().reshape(1)  # a 1-element tensor: condition() never calls float() on it
    for k in range(cidx.shape[-1]):
        use = ckeep[..., k, None]  # (B, M, 1)
        if not bool(use.any()):
            break  # crossings are sorted first, so nothing follows
        sl = slice(k, k + 1)
        mu_new, sig_new, _ = condition(mu, sigma, Hc[:, :, sl], bc[:, :, sl], noise, y_c[:, :, sl], rho2)
        mu = torch.where(use, mu_new, mu)
        sigma = torch.where(use[..., None], sig_new, sigma)

    # Prediction of the future under every conditioned model; mixture by the intent posterior.
    fmask = episode.future_mask
    s_f = (v[..., None] * t_future / t_nom[:, None]).clamp(0.0, 1.0)  # (B, M, F)
    Hp, bp = models.basis(s_f)
    mean = (Hp @ mu[:, :, None, :, None])[..., 0] + bp  # (B, M, F, D)
    cov_f = Hp @ sigma[:, :, None] @ Hp.transpose(-1, -2) + torch.diag_embed(noise)[None, :, None]
    chol = psd_safe_cholesky(cov_f)
    z = torch.linalg.solve_triangular(chol, (episode.y_future[:, None] - mean)[..., None], upper=False)[..., 0]
    logdet = 2 * chol.diagonal(dim1=-2, dim2=-1).log().sum(-1)
    lp_step = -0.5 * (z.square().sum(-1) + logdet + D * _LOG_2PI)  # (B, M, F)
    lp_traj = (lp_step * fmask[:, None]).sum(-1)  # (B, M)
    n_future = (fmask.sum(-1) * D).clamp_min(1).to(dtype)
    nlpd = -torch.logsumexp(log_post + lp_traj, dim=-1) / n_future

    cross_entropy = -log_post.gather(-1, episode.label[:, None])[:, 0]
    selected = log_post.argmax(-1)
    pick = selected[:, None, None, None].expand(B, 1, *mean.shape[2:])
    mean_sel = mean.gather(1, pick)[:, 0]
    std_sel = cov_f.diagonal(dim1=-2, dim2=-1).sqrt().gather(1, pick)[:, 0]
    sq = ((mean_sel - episode.y_future).square().sum(-1) * fmask).sum(-1)
    rmse = (sq / n_future).sqrt()
    return EpisodeResult(nlpd=nlpd, cross_entropy=cross_entropy, correct=selected == episode.label, rmse=rmse,
                         speed=v, log_posterior=log_post, mean=mean_sel, std=std_sel, onset_shift=shift)
