"""The tuning objective: a scan of the shipped :meth:`MotionPredictor.step` over an episode, scored on the true future.

One *episode* is a demonstration cut at a progress point: the observed prefix ``y`` (from the labelled onset on)
and the future ``y_future`` that the predictor must forecast. :func:`run_episode`

1. rebuilds what the predictor precomputes from its parameters (:meth:`MotionPredictor.refresh`: the ``Sigma_y``
   tables and the belief's speed prior), in the autograd graph;
2. starts every stream inside a motion at the labelled onset (``start="onset"``: :func:`onset_state`), or idle
   at the start of the lead-in before it (``start="stream"``: the predictor's own onset rule finds it, soft-DTW
   gives ``gamma`` a gradient);
3. runs ``predictor.step`` over every sample, keeping each stream's state after its own last prefix sample;
4. scores the predictor's own predictive distribution ``predictor.predict(state, ahead)`` of the true future (the
   joint density of up to ``max_future`` future samples, per sample and joint: NLPD) and the intent posterior of
   the state (a bounded cross-entropy, ``-log(eps + (1 - eps) p(true model))``, at most ``-log(eps)`` per pair,
   so that a few confidently wrong pairs cannot make up the loss).

Nothing of the pipeline is written here: the speed, posterior, conditioning and forecast are the step's and
``predict``'s, so the tuned values are fitted on the computation users run, and gradients are those of the
shipped step (tests/training/test_objective.py checks them against finite differences).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["Episode", "EpisodeResult", "run_episode", "onset_state", "episode_loss", "DEFAULT_EPS"]

#: floor of the true model's probability in the bounded cross-entropy: at most -log(0.05) = 3.0 nats per pair
DEFAULT_EPS = 0.05


@dataclass
class Episode:
    """A padded batch of (observed prefix, future) pairs, times in seconds since the labelled onset.

    Shape:
        y: (B, T, D); t: (B, T); mask: (B, T) bool, False on padding (right);
        y_future: (B, F, D); t_future: (B, F); future_mask: (B, F) bool; label: (B,) model index.
        progress: (B,) observed fraction of the demonstration.
        lead: (B, L, D) samples just before the labelled onset (right-aligned), for ``start="stream"``;
        lead_mask: (B, L) bool, False on the left padding.
    """

    y: Tensor
    t: Tensor
    mask: Tensor
    y_future: Tensor
    t_future: Tensor
    future_mask: Tensor
    label: Tensor
    progress: Tensor
    lead: Tensor | None = None
    lead_mask: Tensor | None = None


@dataclass
class EpisodeResult:
    """Per-episode outputs of :func:`run_episode`.

    Shape:
        nlpd, cross_entropy, correct, rmse, active: (B,); speed, log_posterior: (B, M);
        mean, std: (B, F, D) the predictive mean and standard deviation at every future sample (NaN where the
        future is padding or the stream is not inside a motion).
    """

    nlpd: Tensor
    cross_entropy: Tensor
    correct: Tensor
    rmse: Tensor
    speed: Tensor
    log_posterior: Tensor
    mean: Tensor
    std: Tensor
    active: Tensor
    state: object = None  # the PredictorState after each pair's last prefix sample


def onset_state(predictor, batch_size: int):
    """The state of ``batch_size`` streams whose motion starts at their next sample (the labelled onset): what
    the predictor's onset stage sets when it detects a start at that sample with nothing buffered before it
    (``v0``, ``P0``, the priors; with the phase belief its prior over the grid and that prior's moments).

    Shape:
        -> :class:`~torchmotion.online.state.PredictorState` of batch ``batch_size``.
    """
    from torchmotion.functional.phase_belief import belief_moments

    state = predictor.initial_state(batch_size)
    B = batch_size
    f = state.speed
    new = dict(active=torch.ones_like(state.active), onset=torch.zeros_like(state.onset),
               onset_clock=torch.zeros_like(state.onset_clock),
               variance=predictor.initial_variance.to(f.dtype).expand_as(state.variance),
               selected=predictor.tables.log_prior.argmax().expand(B).clone())
    if predictor.config.phase == "belief":
        grid = predictor.belief_grid
        log_belief = grid.log_prior.expand_as(state.log_belief)
        origin, speed, variance = belief_moments(log_belief, grid)
        new.update(log_belief=log_belief, origin=origin, speed=speed, variance=variance)
    return state._replace(**new)


def _select_rows(mask: Tensor, new, old):
    """``new`` where ``mask`` (B,), else ``old``, field by field of two states."""
    out = []
    for a, b in zip(new, old):
        m = mask.view(-1, *([1] * (a.dim() - 1)))
        out.append(torch.where(m, a, b))
    return type(new)(*out)


def _rows(state, b: int):
    return type(state)(*(x[b:b + 1] for x in state))


def _check_rate(predictor, episode: Episode) -> None:
    t, mask = episode.t, episode.mask
    if t.shape[1] < 2:
        return
    both = mask[:, 0] & mask[:, 1]
    if bool(both.any()):
        dt = (t[:, 1] - t[:, 0])[both]
        want = 1.0 / predictor.rate
        if not bool(((dt - want).abs() <= 1e-6 * want).all()):
            raise ValueError(f"run_episode: the episode's samples are {float(dt[0]):.6g} s apart, the predictor runs "
                             f"at {predictor.rate:g} Hz ({want:.6g} s): serve the pairs at the database's rate "
                             f"(PairDataset stride 1)")


def run_episode(predictor, episode: Episode, *, start: str = "onset", max_future: int = 50,
                eps: float = DEFAULT_EPS) -> EpisodeResult:
    """Scan ``predictor.step`` over ``episode`` and score its forecast and intent (see the module docstring).

    Args:
        predictor: a :class:`~torchmotion.online.MotionPredictor` (its ``params`` are what gradients reach).
        episode: the pairs, at the predictor's rate.
        start: ``"onset"`` (every stream inside a motion from its first prefix sample, the labelled onset) or
            ``"stream"`` (idle from the first lead-in sample: the predictor's onset rule starts the motion; a pair
            whose onset is not found by the end of its prefix is not ``active`` and scores NaN).
        max_future: score the joint density of at most this many future samples, spread evenly.
        eps: floor of the true model's probability in the bounded cross-entropy.

    Shape:
        see :class:`Episode` and :class:`EpisodeResult`.
    """
    if start not in ("onset", "stream"):
        raise ValueError(f"run_episode: start must be 'onset' or 'stream', got {start!r}")
    _check_rate(predictor, episode)
    dtype = predictor.tables.prior_mean.dtype
    y, mask = episode.y.to(dtype), episode.mask
    B, T, D = y.shape
    predictor.refresh()
    if start == "onset":
        state = onset_state(predictor, B)
        Y, keep = y, mask
    else:
        if episode.lead is None:
            raise ValueError("run_episode(start='stream') needs episodes with a lead-in (FoldDataModule(lead_in=...))")
        Y = torch.cat([episode.lead.to(dtype), y], 1)
        keep = torch.cat([episode.lead_mask, mask], 1)
        state = predictor.initial_state(B)
    # samples that are not there (left padding of the lead-in, right padding of the prefix) are NaN: the step skips
    # them (only its input clock advances), and each stream's state is kept after its own last real sample
    Y = torch.where(keep[..., None], Y, torch.full_like(Y, float("nan")))
    last = keep.shape[1] - 1 - keep.flip(1).long().argmax(1)  # index of each stream's last real sample
    final = state
    for n in range(Y.shape[1]):
        _, state = predictor.step(Y[:, n], state)
        at = last == n
        if bool(at.any()):
            final = state if bool(at.all()) else _select_rows(at, state, final)
    state = final

    t_last = episode.t.to(dtype).gather(1, mask.long().sum(1, keepdim=True).clamp_min(1) - 1)[:, 0]
    F = episode.y_future.shape[1]
    nan = torch.full((), float("nan"), dtype=dtype)
    mean = torch.full((B, F, D), float("nan"), dtype=dtype)
    std = mean.clone()
    nlpd, sq = [], []
    for b in range(B):
        fidx = torch.nonzero(episode.future_mask[b]).flatten()
        if not bool(state.active[b]) or fidx.numel() == 0:
            nlpd.append(nan)
            sq.append(nan)
            continue
        pick = fidx[torch.linspace(0, fidx.numel() - 1, min(max_future, fidx.numel())).round().long()]
        ahead = episode.t_future[b, pick].to(dtype) - t_last[b]
        dist = predictor.predict(_rows(state, b), ahead)
        truth = episode.y_future[b, pick].to(dtype).reshape(1, -1)
        nlpd.append(-dist.log_prob(truth)[0] / truth.shape[-1])
        with torch.no_grad():  # the forecast at every future sample, for the scores and the figures
            full = predictor.predict(_rows(state, b), episode.t_future[b, fidx].to(dtype) - t_last[b])
            m, v = full.mean.view(-1, D), full.variance.view(-1, D)
            mean[b, fidx], std[b, fidx] = m, v.clamp_min(0).sqrt()
            sq.append((m - episode.y_future[b, fidx].to(dtype)).square().mean().sqrt())
    log_post = state.log_posterior
    p_true = log_post.gather(-1, episode.label[:, None])[:, 0].exp()
    cross_entropy = -torch.log(eps + (1.0 - eps) * p_true)
    correct = (log_post.argmax(-1) == episode.label) & state.active
    return EpisodeResult(nlpd=torch.stack(nlpd), cross_entropy=cross_entropy, correct=correct, rmse=torch.stack(sq),
                         speed=state.speed, log_posterior=log_post, mean=mean, std=std, active=state.active,
                         state=state)


def episode_loss(result: EpisodeResult, cross_entropy_weight: float = 1.0) -> tuple[Tensor, Tensor, Tensor]:
    """``(loss, nlpd, cross_entropy)``: the means over the active pairs of the NLPD and the bounded cross-entropy,
    ``loss = nlpd + cross_entropy_weight * cross_entropy``. No active pair: all three are 0 (no gradient)."""
    active = result.active & torch.isfinite(result.nlpd)
    n = active.sum().clamp_min(1).to(result.nlpd.dtype)
    zero = torch.zeros_like(result.nlpd)
    nlpd = torch.where(active, result.nlpd, zero).sum() / n
    ce = torch.where(active, result.cross_entropy, zero).sum() / n
    if not math.isfinite(cross_entropy_weight):
        raise ValueError(f"cross_entropy_weight must be finite, got {cross_entropy_weight}")
    return nlpd + cross_entropy_weight * ce, nlpd, ce
