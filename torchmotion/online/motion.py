"""The stages inside a motion: phase speed, intent, conditioning at every 5 % of progress, the end test, the output.

Functions of the :class:`~torchmotion.online.MotionPredictor` ``pred`` (its tables, config, noise parameters and
constant buffers) and of explicit state fields; nothing is updated in place. ``run`` is the mask of the streams
that take part (None: all of them, no masks); ``streams``: the ring-buffer row of each of the B streams passed
when the predictor left the others out (see :func:`~torchmotion.online.steps.read_buffer`).
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchmotion.functional._constants import row_starts
from torchmotion.functional.intent import intent_log_posterior
from torchmotion.functional.phase_belief import (
    belief_evidence,
    belief_marginal_log_likelihood,
    belief_moments,
    belief_update,
)
from torchmotion.online.state import StepOutput
from torchmotion.online.steps import (
    condition_on,
    condition_pairs,
    estimate_intent,
    estimate_phase,
    fills,
    mean_function,
    predict_at,
    read_buffer,
)

__all__ = ["advance_motion", "model_phase", "condition_progress", "step_output", "flat_index", "selected_posterior"]


def advance_motion(pred, run, speed, variance, log_post, selected, mu, Sigma, n_cond, nis, origin, log_belief, y,
                   elapsed, buffer, buffer_clock, count, onset, onset_clock, streams=None, min_start=None):
    """Phase speed, intent, conditioning and the end test of the streams in ``run`` (all when None).

    ``min_start``: the earliest sample of the motion (count units, the end of the last one) (B,) long: the phase
    belief's intent reads no sample before it (None: 0).

    Returns:
        The new ``(speed, variance, log_post, selected, mu, Sigma, n_cond, nis, origin, log_belief, ended)`` and the
        phase.

    Shape:
        speed, variance, log_post, n_cond, nis, origin: (B, M); log_belief: (B, M, G); selected, elapsed, count,
        onset, onset_clock: (B,); mu: (B, M, m); Sigma: (B, M, m, m); y: (B, D); buffer: (B or all, C, D) -> the
        same, ended (B,), phase (B, M).
    """
    if run is not None and streams is None and run.shape[0] > _COMPACT_IDLE and not torch.jit.is_tracing():
        n_run = int(run.sum())
        if 0 < n_run <= run.shape[0] - _COMPACT_IDLE:  # enough streams idle to be worth leaving out
            return _advance_running(pred, run, (speed, variance, log_post, selected, mu, Sigma, n_cond, nis, origin,
                                                log_belief), y, elapsed, buffer, buffer_clock, count, onset,
                                    onset_clock, min_start)
    tb, cfg = pred.tables, pred.config
    if cfg.phase == "belief":
        return _advance_belief(pred, run, speed, variance, log_post, selected, mu, Sigma, n_cond, nis, origin,
                               log_belief, y, elapsed, buffer, buffer_clock, count, onset, onset_clock, streams,
                               min_start)
    noise_var = tb.sigma_avg_sq * pred.noise_scale
    fn = mean_function(tb, selected, selected_posterior(mu, Sigma, selected)[0]) \
        if cfg.phase_uses_conditioned_mean else None  # None: the prior means, from the tables
    e1 = elapsed[:, None]  # one view for the IEKF and the phase
    v_new, p_new = estimate_phase(tb, cfg, speed, variance, e1, y, fn, pred.process_noise, noise_var,
                                  buffer, buffer_clock, count, onset, onset_clock, streams)
    if run is None:
        speed, variance = v_new, p_new
    else:
        r1 = run[:, None]
        speed, variance = torch.where(r1, v_new, speed), torch.where(r1, p_new, variance)
    lp = estimate_intent(tb, cfg, speed, buffer, buffer_clock, count, onset, onset_clock, pred._spread, streams)
    if run is None:
        log_post, selected = lp, lp.argmax(-1)
    else:
        log_post = torch.where(r1, lp, log_post)
        selected = torch.where(run, log_post.argmax(-1), selected)
    phase = model_phase(tb, speed, elapsed, e1)
    mu, Sigma, n_cond, nis = condition_progress(pred, run, speed, phase, mu, Sigma, n_cond, nis, elapsed, buffer,
                                                buffer_clock, count, onset, onset_clock, streams)
    ended = _end_test(pred, run, phase, selected, elapsed)
    return speed, variance, log_post, selected, mu, Sigma, n_cond, nis, origin, log_belief, ended, phase


def _belief_intent(pred, log_belief, buffer, buffer_clock, count, onset, onset_clock, streams=None, min_start=None):
    """``log p(a | y)``: each model's evidence marginalised over the belief's ``belief_intent_points`` most probable
    grid points (their prior weight times eq. 4's joint density of at most ``max_intent_obs`` samples spread evenly
    from the earliest origin on); with ``belief_intent_points = 0``, the belief's own per-sample evidence."""
    tb, cfg, grid = pred.tables, pred.config, pred.belief_grid
    K = min(int(cfg.belief_intent_points), log_belief.shape[-1])
    if K == 0:
        return intent_log_posterior(belief_evidence(log_belief), tb.log_prior)
    C = buffer.shape[1]
    last = count - 1
    start = torch.ceil(onset + cfg.belief_origin_min).long()
    if min_start is not None:  # not the last motion's samples (the belief's own first sample, as it started it)
        start = torch.maximum(start, min_start)
    first = torch.maximum(start, count - C).clamp(min=0).clamp_max(last)
    L = pred._spread.shape[-1] // 2
    rows = torch.nn.functional.embedding(last - first, pred._spread)
    index, keep = first.unsqueeze(-1) + rows[..., :L], rows[..., L:]
    obs, clk = read_buffer(buffer, buffer_clock, index, streams)
    t = (clk - onset_clock.unsqueeze(-1)).to(log_belief.dtype)
    lw = log_belief.detach() if log_belief.requires_grad else log_belief
    top = lw.topk(K, -1).indices  # (B, M, K)
    M, G, D, m = tb.n_models, tb.grid_size, tb.n_joints, tb.n_latent
    factor = tb.intent_factor.view(M, G + 1, D, m + 1)[:, :G]
    ll = belief_marginal_log_likelihood(obs, t, keep.to(log_belief.dtype), grid.origin[top], grid.speed[top],
                                        tb.duration_samples, factor, tb.noise_rsqrt_column[:, 0], tb.noise_log_norm)
    return intent_log_posterior(torch.logsumexp(grid.log_prior[top] + ll, -1), tb.log_prior)


def _end_test(pred, run, phase, selected, elapsed):
    """The motion ends when the selected model's phase reaches ``end_phase`` or after its timeout."""
    phase_sel = phase.take(flat_index(selected, phase.shape[-1]))
    timeout = elapsed > pred._max_duration.take(selected)
    ended = (phase_sel >= pred.config.end_phase - 1e-6) | timeout
    return ended if run is None else run & ended


def _advance_belief(pred, run, speed, variance, log_post, selected, mu, Sigma, n_cond, nis, origin, log_belief, y,
                    elapsed, buffer, buffer_clock, count, onset, onset_clock, streams=None, min_start=None):
    """:func:`advance_motion` with the phase belief: the sample's evidence added to every model's grid, the intent
    from each model's evidence (marginalised over its grid), each model's phase from the belief's mean origin and
    speed, conditioning at that phase."""
    tb, cfg = pred.tables, pred.config
    grid = pred.belief_grid
    t = elapsed * tb.rate  # input samples since the detected onset
    w = pred.belief_obs_weight  # a Python number unless it is being tuned (belief_update's one fused op)
    lb = belief_update(log_belief, y, t, grid, tb.duration_samples, tb.belief_table, w if w.requires_grad else float(w))
    o_new, v_new, p_new = belief_moments(lb, grid)
    lp = _belief_intent(pred, lb, buffer, buffer_clock, count, onset, onset_clock, streams, min_start)
    if run is None:
        log_belief, origin, speed, variance, log_post, selected = lb, o_new, v_new, p_new, lp, lp.argmax(-1)
    else:
        r1 = run[:, None]
        log_belief = torch.where(r1[..., None], lb, log_belief)
        origin, speed, variance = (torch.where(r1, a, b) for a, b in ((o_new, origin), (v_new, speed),
                                                                        (p_new, variance)))
        log_post = torch.where(r1, lp, log_post)
        selected = torch.where(run, log_post.argmax(-1), selected)
    e_model = (elapsed[:, None] - origin / tb.rate).clamp_min(0.0)  # each model's time since its origin (B, M)
    phase = model_phase(tb, speed, elapsed, e_model)
    mu, Sigma, n_cond, nis = condition_progress(pred, run, speed, phase, mu, Sigma, n_cond, nis, elapsed, buffer,
                                                buffer_clock, count, onset, onset_clock, streams, origin)
    ended = _end_test(pred, run, phase, selected, elapsed)
    return speed, variance, log_post, selected, mu, Sigma, n_cond, nis, origin, log_belief, ended, phase


#: a masked batch with at least this many streams idle runs only the others, gathered (the gathers cost ~25 ops,
#: ~0.15 ms; each stream ~5 us of the stages: 1,000 streams, 750-820 running, 7.98 -> 6.48 ms per call)
_COMPACT_IDLE = 48
#: step_output predicts only the streams in a motion when at least this many are idle (its ~5 more ops cost
#: ~25 us; each stream left out saves ~0.1 us: 1,000 streams, 30-75 % active, 0.345 -> 0.299 ms per call)
_PREDICT_IDLE = 256


def _advance_running(pred, run, carried, y, elapsed, buffer, buffer_clock, count, onset, onset_clock,
                     min_start=None):
    """:func:`advance_motion` of the streams in ``run`` only: their rows gathered, advanced without masks (the ring
    buffers read in place), written back; the others keep theirs. The same values as the masked pass, in
    the running streams' share of its time plus the gathers' (see ``_COMPACT_IDLE``).
    """
    sub = torch.nonzero(run).flatten()
    y_, elapsed_, count_, onset_, onset_clock_ = (x.index_select(0, sub) for x in (y, elapsed, count, onset,
                                                                                    onset_clock))
    *part, ended_run, _ = advance_motion(pred, None, *(x.index_select(0, sub) for x in carried), y_, elapsed_,
                                         buffer, buffer_clock, count_, onset_, onset_clock_, sub,
                                         None if min_start is None else min_start.index_select(0, sub))
    new = [x.index_copy(0, sub, p) for x, p in zip(carried, part)]
    ended = torch.zeros_like(run).index_copy(0, sub, ended_run)
    return (*new, ended, origin_phase(pred.tables, new[0], elapsed, new[8]))


def model_phase(tables, speed: Tensor, elapsed: Tensor, column: Tensor | None = None) -> Tensor:
    """Phase ``s = v t / T`` of every model, clamped to ``[0, 1]``; ``column``: ``elapsed[:, None]`` when the caller
    has it.

    Shape:
        speed: (B, M); elapsed: (B,) -> (B, M).
    """
    return (speed * (elapsed[:, None] if column is None else column) / tables.duration).clamp(0.0, 1.0)


def origin_phase(tables, speed: Tensor, elapsed: Tensor, origin: Tensor) -> Tensor:
    """Phase of every model whose motion started ``origin`` samples after the detected onset (``elapsed``
    seconds ago).

    Shape:
        speed, origin: (B, M); elapsed: (B,) -> (B, M).
    """
    return model_phase(tables, speed, elapsed, (elapsed[:, None] - origin / tables.rate).clamp_min(0.0))


def condition_progress(pred, run, speed, phase, mu, Sigma, n_cond, nis, elapsed, buffer, buffer_clock, count,
                       onset, onset_clock, streams=None, origin=None):
    """Condition every model on each multiple of 5 % of its own progress crossed since the last step.

    ``origin``: each model's time origin in samples after the onset (B, M) (the phase belief's), None: 0.

    Returns:
        The new ``(mu, Sigma, n_cond, nis)``.

    Shape:
        as :func:`advance_motion`; phase: (B, M).
    """
    tb, cfg = pred.tables, pred.config
    reached = (phase.detach() if phase.requires_grad else phase) / cfg.conditioning_every + 1e-9
    k_target = torch.floor(reached).long().clamp(max=cfg.n_conditioning)
    need = n_cond < k_target if run is None else run[:, None] & (n_cond < k_target)
    if need.numel() >= 64 and not torch.jit.is_tracing():  # a large batch: the pairs that need it, listed
        return _condition_listed(pred, speed, mu, Sigma, n_cond, nis, need, k_target, buffer, buffer_clock,
                                 count, onset, onset_clock, streams, origin)
    bounds = None
    while bool(need.any()):  # about one step in ten: the bounds below are only computed then
        if bounds is None:  # the same in every pass of the loop (a new motion crosses several 5 % marks at once)
            rho_sq = pred.conditioning_noise
            bounds = _mark_bounds(pred, speed, count, onset, onset_clock, origin)
        y_k, s_k = _mark_samples(pred, n_cond + 1, speed, bounds, buffer, buffer_clock, streams)
        mu, Sigma, nis_k = condition_on(tb, mu, Sigma, s_k, y_k, rho_sq, need)
        nis = torch.where(need, nis_k, nis)
        n_cond = n_cond + need.long()
        need = n_cond < k_target if run is None else run[:, None] & (n_cond < k_target)
    return mu, Sigma, n_cond, nis


def _mark_bounds(pred, speed, count, onset, onset_clock, origin=None) -> tuple[Tensor, ...]:
    """What locating any 5 % mark reads, per stream: ``(onset, first, last, speed, onset_clock)`` as columns
    (onset, first and last buffered sample in count units; the speed detached and kept from 0). With ``origin``
    (B, M), the onsets are each model's origin (``onset + origin``, (B, M)): the marks then lie after it.

    Shape:
        speed: (B, M); count, onset, onset_clock: (B,) -> (B, 1) each, speed (B, M).
    """
    last = (count - 1).to(onset.dtype)[:, None]  # (absolute indices: float64 in the state)
    onset_v = (onset.detach() if onset.requires_grad else onset)[:, None]
    onset_clock = onset_clock[:, None]
    if origin is not None:
        # where a mark lies (a sample index) is a discrete choice: located with the detached origin; the phase of
        # that sample moves with the origin (onset_clock is only read for it), so its gradient is kept
        shift = (origin.detach() if origin.requires_grad else origin).to(onset_v.dtype)
        onset_v, onset_clock = onset_v + shift, onset_clock + origin.to(onset_v.dtype)
    first = torch.maximum(torch.ceil(onset_v), last - pred.capacity + 1)
    speed_v = speed.detach() if speed.requires_grad else speed
    return onset_v, first, last, speed_v.clamp_min(1e-6), onset_clock


def _mark_samples(pred, mark, speed, bounds, buffer, buffer_clock, streams) -> tuple[Tensor, Tensor]:
    """The buffered sample where each model's phase crossed its mark ``k`` (``k`` times 5 %) under its current
    speed estimate, and the phase of that sample: ``(y_k, s_k)``.

    Shape:
        mark: (B, M) or (B, J, M) long (J marks per pair); speed and ``bounds`` broadcast to it -> y_k (B, M, D) or
        (B, J M, D), s_k like ``mark``.
    """
    tb, T = pred.tables, pred.tables.duration
    onset, first, last, speed_v, onset_clock = bounds
    t_k = mark.to(speed.dtype) * pred.config.conditioning_every * T / speed_v
    at = torch.minimum(torch.maximum(onset + (t_k * tb.rate).clamp(max=1e9), first), last)
    index = torch.round(at).long()
    if index.dim() > 2:  # (B, J, M): the buffer reads per stream row
        index = index.view(index.shape[0], -1)
    y_k, clk = read_buffer(buffer, buffer_clock, index, streams)
    if clk.dim() != at.dim():
        clk = clk.view(at.shape)
    t_obs = ((clk - onset_clock).to(speed.dtype) / tb.rate).clamp_min(0.0)  # (the difference in float64)
    return y_k, (speed * t_obs / T).clamp(0.0, 1.0)


def _condition_listed(pred, speed, mu, Sigma, n_cond, nis, need, k_target, buffer, buffer_clock, count,
                      onset, onset_clock, streams, origin=None):
    """:func:`condition_progress` of a large batch: the (stream, model) pairs that need it, gathered once.

    Every pending 5 % mark of every such pair is located and read from the buffer in one pass (the marks depend
    on the speed and the mark's number, not on the conditioning before them); only the Kalman updates run in
    sequence, one per mark, on the pairs with that many marks pending. The pairs are sorted by their number of
    pending marks, so those of the j-th update are a prefix. Same updates, in the same order per pair, as one
    masked pass per mark (results identical to round-off).
    """
    if not bool(need.any()):
        return mu, Sigma, n_cond, nis
    tb = pred.tables
    B, M, m = mu.shape
    pend = (k_target - n_cond) * need  # marks pending per pair (0 where none or not running)
    idx = torch.nonzero(need.reshape(-1)).squeeze(-1)
    counts, order = pend.reshape(-1).index_select(0, idx).sort(descending=True)
    counts = counts.tolist()
    J = counts[0]  # updates in sequence: the most marks any pair has pending
    if J > 1:
        idx = idx.index_select(0, order)
    sizes = [sum(1 for c in counts if c > j) for j in range(J)]  # pairs in the j-th update (a prefix)
    # the pending marks of every pair: n_cond + 1 ... n_cond + J, as (B, J, M) (the buffer reads per stream row)
    mark = n_cond[:, None, :] + torch.arange(1, J + 1, device=n_cond.device)[:, None] if J > 1 else n_cond + 1
    bounds = _mark_bounds(pred, speed, count, onset, onset_clock, origin)
    if J > 1:  # one more axis for the marks
        bounds = tuple(x.unsqueeze(1) for x in bounds)
    y_k, s_k = _mark_samples(pred, mark, speed[:, None] if J > 1 else speed, bounds, buffer, buffer_clock, streams)
    # entries of the j-th update in the flat (B, J, M): pair (b, a) at b J M + j M + a
    base = idx if J == 1 else idx + torch.div(idx, M, rounding_mode="floor") * ((J - 1) * M)
    s_k, y_k = s_k.reshape(-1), y_k.reshape(-1, y_k.shape[-1])
    model = torch.remainder(idx, M)
    rho_sq = pred.conditioning_noise
    mu_c, Sigma_c = mu.reshape(-1, m).index_select(0, idx), Sigma.reshape(-1, m, m).index_select(0, idx)
    done = []  # (mu, Sigma, nis) of the pairs finished after each update, last rows first
    for j, n in enumerate(sizes):
        e = base[:n] if j == 0 else base[:n] + j * M
        mu_c, Sigma_c, nis_c = condition_pairs(tb, mu_c[:n], Sigma_c[:n], s_k.index_select(0, e),
                                               y_k.index_select(0, e), rho_sq, model[:n])
        n_next = sizes[j + 1] if j + 1 < J else 0
        if n_next < n:
            done.append((mu_c[n_next:], Sigma_c[n_next:], nis_c[n_next:]))
    if len(done) > 1:
        done.reverse()
        mu_p, Sigma_p, nis_p = (torch.cat(parts) for parts in zip(*done))
    else:
        mu_p, Sigma_p, nis_p = done[0]
    mu = mu.reshape(-1, m).index_copy(0, idx, mu_p).view(B, M, m)
    Sigma = Sigma.reshape(-1, m, m).index_copy(0, idx, Sigma_p).view(B, M, m, m)
    nis = nis.reshape(-1).index_copy(0, idx, nis_p).view(B, M)
    return mu, Sigma, n_cond + pend, nis


def step_output(pred, valid, active, detected, ended, onset_clock, speed, elapsed, log_post, selected, mu, Sigma,
                nis, phase=None, one_active: bool | None = None, timed_out: Tensor | None = None,
                origin: Tensor | None = None) -> StepOutput:
    """The step's output; ``phase`` is the per-model phase when the motion stage computed it for all streams;
    ``one_active``: whether the only stream is in a motion (eager, one stream), else tested here; ``timed_out``:
    the streams of ``ended`` whose motion ended by the timeout (None: none of them); ``origin``: each model's time
    origin after the onset in samples (B, M), None: 0.

    Shape:
        valid, active, detected, ended, timed_out, onset_clock, elapsed, selected: (B,); speed, log_post, nis: (B, M);
        mu: (B, M, m); Sigma: (B, M, m, m) -> :class:`StepOutput` of (B, ...) fields.
    """
    tb = pred.tables
    nan = float("nan")
    B, M, D = active.shape[0], tb.n_models, tb.n_joints
    timed_out = torch.zeros_like(ended) if timed_out is None else timed_out
    if not (bool(active.any()) if one_active is None else one_active):  # every stream idle: nothing to predict
        f = dict(dtype=speed.dtype, device=speed.device)
        return StepOutput(
            active=active, detected=detected, ended=ended,
            onset=torch.full((B,), -1, dtype=torch.long, device=speed.device),
            onset_time=torch.full((B,), nan, dtype=onset_clock.dtype, device=speed.device), phase=torch.full((B, M), nan, **f),
            speed=torch.full((B, M), nan, **f), log_posterior=torch.full((B, M), nan, **f),
            selected=torch.full((B,), -1, dtype=torch.long, device=speed.device),
            mean=torch.full((B, D), nan, **f), std=torch.full((B, D), nan, **f), nis=torch.full((B,), nan, **f),
            valid_sample=valid, timed_out=timed_out,
            motion_start=torch.full((B,), nan, dtype=onset_clock.dtype, device=speed.device),
        )
    flat = flat_index(selected, M)
    if origin is not None and origin.shape[-1] and pred.config.phase == "belief":
        phase = origin_phase(tb, speed, elapsed, origin) if phase is None else phase
        origin_sel = origin.take(flat)
        start = onset_clock + origin_sel.to(onset_clock.dtype)
        elapsed = (elapsed - origin_sel / tb.rate).clamp_min(0.0)  # the selected model's time since its origin
    else:
        phase = model_phase(tb, speed, elapsed) if phase is None else phase
        start = onset_clock
    n_active = B if one_active else int(active.sum())
    few = n_active <= B - _PREDICT_IDLE and not torch.jit.is_tracing()
    if few:  # a large batch, many streams idle: the prediction of the streams in a motion only (scattered back)
        rows = torch.nonzero(active).flatten()
        sel, flat_a, elapsed_a = (x.index_select(0, rows) for x in (selected, flat, elapsed))
    else:
        sel, flat_a, elapsed_a = selected, flat, elapsed
    v_sel = speed.take(flat_a)
    s_f = v_sel * (elapsed_a + pred.config.horizon) / tb.duration.take(sel)  # (the interpolation clamps it)
    mu_sel, Sigma_sel = selected_posterior(mu, Sigma, sel, flat_a)
    mean, var = predict_at(tb, mu_sel, Sigma_sel, sel, s_f)  # (B or active, D)
    nis = nis.take(flat)
    onset = torch.round(onset_clock).long()
    std = var.clamp_min(0).sqrt()
    if n_active == B:  # every stream inside a motion: the masks would select everything
        return StepOutput(active, detected, ended, onset, onset_clock, phase, speed, log_post, selected,
                          mean, std, nis, valid, timed_out, start)
    a1 = active[:, None]
    # where with a cached 0-dim fill: one op per field (a Python scalar costs a scalar_tensor op each)
    nan_t, none_t = fills(speed.dtype, speed.device)
    if few:
        mean, std = (nan_t.expand(B, D).index_copy(0, rows, x) for x in (mean, std))
    else:
        mean, std = torch.where(a1, mean, nan_t), torch.where(a1, std, nan_t)
    return StepOutput(
        active=active,
        detected=detected,
        ended=ended,
        onset=torch.where(active, onset, none_t),
        onset_time=torch.where(active, onset_clock, nan_t),
        phase=torch.where(a1, phase, nan_t),
        speed=torch.where(a1, speed, nan_t),
        log_posterior=torch.where(a1, log_post, nan_t),
        selected=torch.where(active, selected, none_t),
        mean=mean,
        std=std,
        nis=torch.where(active, nis, nan_t),
        valid_sample=valid,
        timed_out=timed_out,
        motion_start=torch.where(active, start, nan_t),
    )


def flat_index(selected: Tensor, M: int) -> Tensor:
    """Index of each stream's selected model in a flattened (B, M) tensor (``take``: one op per field).

    Shape:
        selected: (B,) long -> (B,) long.
    """
    B = selected.shape[0]
    return selected if B == 1 else selected + row_starts(B, M, selected.device)


def selected_posterior(mu: Tensor, Sigma: Tensor, selected: Tensor,
                       flat: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """``mu``, ``Sigma`` of each stream's selected model (one row gather each); ``flat``: given, the rows
    (:func:`flat_index`) of some of the streams only (then n of them).

    Shape:
        mu: (B, M, m); Sigma: (B, M, m, m); selected: (B,) -> (B, m), (B, m, m).
    """
    B, M, m = mu.shape
    flat = flat_index(selected, M) if flat is None else flat
    mu_sel = torch.nn.functional.embedding(flat, mu.reshape(B * M, m))
    Sigma_sel = torch.nn.functional.embedding(flat, Sigma.reshape(B * M, m * m)).view(flat.shape[0], m, m)
    return mu_sel, Sigma_sel
