"""MotionPredictor: onset, phase speed, intent, conditioning and prediction over batches of streams.

Per valid sample of each stream (DESIGN.md sections 4-5)::

    idle:    advance the onset DP rows; every `every` samples apply the onset rule
             -> on a match: active, onset = match start, v = v0, P = P0, (mu, Sigma) = prior
    active:  t = time since onset
             (v, P)_a  <- IEKF (or MHE) update of every model a against y
             log p(a|y) <- intent from <= 30 buffered samples at each model's phases; selected = argmax
             for every model a, while s_a crossed another multiple of 0.05: condition (mu, Sigma)_a on the
                 buffered sample at that phase (process noise rho_cond^2 I, NIS)
             predict mean/std `horizon` seconds ahead from the selected model; the motion ends when s_sel
             reaches 1 (or after max_duration_factor T_nom)

Every model is conditioned at its own progress, all at once (one batched Kalman update over B x M costs
the same number of ops as one over B): when the intent switches models, the newly selected model is
already conditioned on its observations, which is what re-deriving it from the stored observations
at that moment would give (with each observation at the phase estimated when it was taken).

``step`` is pure: it returns a new state and never modifies its input. Samples with NaN/inf are skipped
(flagged ``valid_sample=False``; only the input clock advances). Noise parameters are log-parametrised
``nn.Parameter`` so the training engineer can backpropagate a prediction loss through ``run``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from torchmotion.online.config import OnlineConfig
from torchmotion.online.onset import detect_onset, init_rows, reset_rows, update_rows
from torchmotion.online.state import PredictorState, StepOutput, stack_outputs
from torchmotion.online.steps import (
    condition_on,
    condition_pairs,
    estimate_intent,
    estimate_phase,
    mean_function,
    predict_at,
    read_buffer,
    spread_table,
)
from torchmotion.online.tables import ModelTables

__all__ = ["MotionPredictor"]


def _log_param(value: float, dtype: torch.dtype) -> nn.Parameter:
    return nn.Parameter(torch.tensor(math.log(value), dtype=dtype))


class MotionPredictor(nn.Module):
    """Online recognition and prediction for ``B`` independent streams at the database's rate.

    Args:
        database: a ``MotionDatabase`` (or a sequence of fitted ``TrajectoryModel``) with one joint set
            and one sampling rate.
        config: the :class:`OnlineConfig` (paper defaults when omitted).
        dtype: computation dtype (default: the models').

    Shape:
        step: y (B, D) -> StepOutput of (B, ...) fields; run: Y (B, T, D) -> StepOutput of (B, T, ...).

    >>> # predictor = MotionPredictor(database); out = predictor.run(Y)  # doctest: +SKIP
    """

    def __init__(self, database, config: OnlineConfig | None = None, dtype: torch.dtype | None = None) -> None:
        super().__init__()
        self.config = config or OnlineConfig()
        self.tables = ModelTables(database, self.config.grid_size, dtype)
        dtype = self.tables.prior_mean.dtype
        cfg = self.config
        self.log_process_noise = _log_param(cfg.process_noise, dtype)
        self.log_noise_scale = _log_param(cfg.noise_scale, dtype)
        self.log_conditioning_noise = _log_param(cfg.conditioning_noise, dtype)
        self.log_gamma = _log_param(cfg.gamma, dtype)
        self.log_initial_variance = _log_param(cfg.initial_variance, dtype)
        T = self.tables.duration
        self.capacity = int(math.ceil(cfg.max_duration_factor * float(T.max()) * self.rate)) + cfg.window + 2
        self.register_buffer("_slots", torch.arange(self.capacity), persistent=False)  # ring-buffer slot numbers
        self.register_buffer("_max_duration", cfg.max_duration_factor * T, persistent=False)  # motion timeout (s)
        # the intent's evenly spread samples for every span of the buffer (one gather per step)
        self.register_buffer("_spread", spread_table(self.capacity, cfg.max_intent_obs), persistent=False)

    # ----- parameters (positive through exp) -------------------------------------------------------------
    @property
    def process_noise(self) -> Tensor:
        return self.log_process_noise.exp()

    @property
    def noise_scale(self) -> Tensor:
        return self.log_noise_scale.exp()

    @property
    def conditioning_noise(self) -> Tensor:
        """``rho_cond^2``."""
        return self.log_conditioning_noise.exp()

    @property
    def gamma(self) -> Tensor:
        return self.log_gamma.exp()

    @property
    def initial_variance(self) -> Tensor:
        return self.log_initial_variance.exp()

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.tables.joint_names

    @property
    def names(self) -> list[str]:
        return self.tables.names

    @property
    def rate(self) -> float:
        return self.tables.rate

    # ----- state ---------------------------------------------------------------------------------------------
    def initial_state(self, batch_size: int) -> PredictorState:
        """The idle state of ``batch_size`` streams."""
        tb, cfg = self.tables, self.config
        B, M, D, m, C = batch_size, tb.n_models, tb.n_joints, tb.n_latent, self.capacity
        f = dict(dtype=tb.prior_mean.dtype, device=tb.prior_mean.device)
        i = dict(dtype=torch.long, device=tb.prior_mean.device)
        rows, row_start = init_rows(tb, cfg, B)
        return PredictorState(
            clock=torch.zeros(B, **i), count=torch.zeros(B, **i),
            buffer=torch.zeros(B, C, D, **f), buffer_clock=torch.zeros(B, C, **i),
            rows=rows, row_start=row_start, min_start=torch.zeros(B, **i),
            active=torch.zeros(B, dtype=torch.bool, device=f["device"]),
            onset=torch.zeros(B, **f), onset_clock=torch.zeros(B, **f),
            speed=torch.full((B, M), cfg.initial_speed, **f), variance=torch.full((B, M), cfg.initial_variance, **f),
            log_posterior=tb.log_prior.expand(B, M).clone(), selected=torch.zeros(B, **i),
            mu=tb.prior_mean.expand(B, M, m).clone(), Sigma=tb.prior_covariance.expand(B, M, m, m).clone(),
            n_cond=torch.zeros(B, M, **i), nis=torch.full((B, M), float("nan"), **f),
        )

    def _check_input(self, y: Tensor) -> Tensor:
        if y.dim() != 2 or y.shape[-1] != self.tables.n_joints:
            raise ValueError(
                f"MotionPredictor.step expects samples of shape (B, {self.tables.n_joints}) with joints "
                f"{list(self.joint_names)}, got shape {tuple(y.shape)}"
            )
        return y.to(self.tables.prior_mean.dtype)

    # ----- the step ------------------------------------------------------------------------------------------
    def step(self, y: Tensor, state: PredictorState) -> tuple[StepOutput, PredictorState]:
        """Consume one sample of every stream.

        Args:
            y: the new sample of each stream (NaN/inf rows are skipped and flagged).
            state: from :meth:`initial_state` or the previous step (not modified).

        Returns:
            ``(output, new_state)``.

        Shape:
            y: (B, D) -> output fields (B,), (B, M) or (B, D).
        """
        y = self._check_input(y)
        if y.shape[0] != state.clock.shape[0]:
            raise ValueError(f"batch of {y.shape[0]} samples for a state of {state.clock.shape[0]} streams")
        tb, cfg = self.tables, self.config
        B, C = y.shape[0], self.capacity
        valid = ((y - y) == 0).all(-1)  # finite: y - y is NaN for NaN and inf (2 ops where isfinite takes 4)
        index = state.count  # count index of this sample (when valid)
        every_valid = bool(valid) if B == 1 else bool(valid.all())  # one element: bool() alone (one op less)
        if every_valid:  # the usual case: one out-of-place write per buffer, no masks
            at = (torch.arange(B, device=y.device), torch.remainder(index, C))
            buffer = torch.index_put(state.buffer, at, y)
            buffer_clock = torch.index_put(state.buffer_clock, at, state.clock)
            count = index + 1
        else:
            y = torch.where(valid[:, None], y, torch.zeros_like(y))
            write = (self._slots == torch.remainder(index, C)[:, None]) & valid[:, None]
            buffer = torch.where(write[..., None], y[:, None, :], state.buffer)
            buffer_clock = torch.where(write, state.clock[:, None], state.buffer_clock)
            count = state.count + valid.long()
        clock = state.clock + 1
        gamma = self.gamma if cfg.onset == "soft_dtw" else None

        # --- onset (idle streams only; rows of active streams are not needed: see min_start) ---
        rows, row_start = state.rows, state.row_start
        active, onset, onset_clock = state.active, state.onset, state.onset_clock
        speed, variance, log_post, selected = state.speed, state.variance, state.log_posterior, state.selected
        mu, Sigma, n_cond, nis = state.mu, state.Sigma, state.n_cond, state.nis
        detected = none = torch.zeros_like(valid)
        rows_owned = False  # rows is a tensor made in this step (not the caller's state.rows)
        # one stream (eager): its two flags decide every test below (the traced step keeps the masked tests)
        one = B == 1 and not torch.jit.is_tracing()
        if one:
            was_active = bool(state.active)
            idle, any_idle = valid, every_valid and not was_active
        else:
            idle = valid & ~state.active
            any_idle = bool(idle.any())
        if any_idle:
            sub = self._compact(idle)
            if sub is None:
                rows, row_start = update_rows(tb, cfg, rows, row_start, y, index,
                                              None if bool(idle.all()) else idle, gamma)
            else:  # only the idle streams' rows (identical results, work in proportion)
                r_sub, s_sub = update_rows(tb, cfg, rows, row_start, y.index_select(0, sub),
                                           index.index_select(0, sub), None, gamma, sub)
                rows, row_start = rows.index_copy(0, sub, r_sub), row_start.index_copy(0, sub, s_sub)
                rows_owned = True
            check = idle & (torch.remainder(count, cfg.every) == 0)
            if bool(check.any()):
                dec = detect_onset(tb, cfg, rows, row_start, count, state.min_start, check, gamma)
                detected = dec.detected
                if bool(detected.any()):
                    d1 = detected[:, None]
                    new_onset_clock = state.clock.to(y.dtype) - (index.to(y.dtype) - dec.start)
                    if cfg.onset != "soft_dtw":  # exact input index of the start sample (gaps of NaN samples)
                        _, clk = read_buffer(buffer, buffer_clock, dec.start.long()[:, None])
                        new_onset_clock = clk[:, 0].to(y.dtype)
                    active = active | detected
                    onset = torch.where(detected, dec.start, onset)
                    onset_clock = torch.where(detected, new_onset_clock, onset_clock)
                    speed = torch.where(d1, torch.full_like(speed, cfg.initial_speed), speed)
                    variance = torch.where(d1, self.initial_variance.expand_as(variance), variance)
                    log_post = torch.where(d1, tb.log_prior.expand_as(log_post), log_post)
                    selected = torch.where(detected, dec.model, selected)
                    mu = torch.where(d1[..., None], tb.prior_mean, mu)
                    Sigma = torch.where(d1[..., None, None], tb.prior_covariance, Sigma)
                    n_cond = torch.where(d1, torch.zeros_like(n_cond), n_cond)
                    nis = torch.where(d1, torch.full_like(nis, float("nan")), nis)

        # --- inside a motion ---
        ended = none
        elapsed = ((state.clock.to(y.dtype) - onset_clock) / tb.rate).clamp_min(0.0)
        phase = None
        if one:
            run, now_active = active, was_active or bool(detected.any())
            any_run = every_valid and now_active
        else:
            run = active & valid
            any_run = bool(run.any())
        if any_run:
            carried = (speed, variance, log_post, selected, mu, Sigma, n_cond, nis, ended)
            inputs = (y, elapsed, buffer, buffer_clock, count, onset, onset_clock)
            every_run = one or bool(run.all())
            sub = None if every_run else self._compact(run)
            if every_run:  # no stream to leave untouched: no masks (exactly what the masks would select)
                *carried, phase = self._motion(None, *carried[:-1], *inputs)
            elif sub is None:
                carried = self._motion(run, *carried[:-1], *inputs)[:-1]
            else:  # only the streams inside a motion (identical results, work in proportion; the ring buffers
                # are read in place)
                y_, elapsed_, count_, onset_, onset_clock_ = (x.index_select(0, sub) for x in
                                                              (y, elapsed, count, onset, onset_clock))
                new = self._motion(None, *(x.index_select(0, sub) for x in carried[:-1]), y_, elapsed_, buffer,
                                   buffer_clock, count_, onset_, onset_clock_, sub)
                carried = tuple(x.index_copy(0, sub, n) for x, n in zip(carried, new))
            speed, variance, log_post, selected, mu, Sigma, n_cond, nis, ended = carried
        out = self._output(valid, active, detected, ended, onset_clock, speed, elapsed, log_post, selected, mu,
                           Sigma, nis, phase, now_active if one else None)
        min_start = state.min_start
        if bool(ended) if one else bool(ended.any()):  # later matches must start after this motion
            min_start = torch.where(ended, count, min_start)
            rows, row_start = reset_rows(cfg, rows, row_start, ended, rows_owned)
            active = active & ~ended
        new_state = PredictorState(clock, count, buffer, buffer_clock, rows, row_start, min_start, active,
                                   onset, onset_clock, speed, variance, log_post, selected, mu, Sigma, n_cond,
                                   nis)
        return out, new_state

    @staticmethod
    def _compact(mask: Tensor) -> Tensor | None:
        """Indices of the streams in ``mask`` when they are few enough to be worth gathering, else None."""
        B = mask.shape[0]
        if B == 1:
            return None
        if int(mask.sum()) > 0.75 * B:
            return None
        return torch.nonzero(mask).flatten()

    def _motion(self, run, speed, variance, log_post, selected, mu, Sigma, n_cond, nis, y, elapsed, buffer,
                buffer_clock, count, onset, onset_clock, streams=None):
        """Phase speed, intent, conditioning and the end test of the streams in ``run`` (all when None).

        ``streams``: the ring-buffer row of each stream when the others were left out (see ``read_buffer``).

        Returns the new ``(speed, variance, log_post, selected, mu, Sigma, n_cond, nis, ended)`` and the phase.
        """
        tb, cfg = self.tables, self.config
        noise_var = tb.sigma_avg_sq * self.noise_scale
        fn = mean_function(tb, selected, self._selected(mu, Sigma, selected)[0]) \
            if cfg.phase_uses_conditioned_mean else None  # None: the prior means, from the tables
        e1 = elapsed[:, None]  # one view for the IEKF and the phase
        v_new, p_new = estimate_phase(tb, cfg, speed, variance, e1, y, fn, self.process_noise, noise_var,
                                      buffer, buffer_clock, count, onset, onset_clock, streams)
        if run is None:
            speed, variance = v_new, p_new
        else:
            r1 = run[:, None]
            speed, variance = torch.where(r1, v_new, speed), torch.where(r1, p_new, variance)
        lp = estimate_intent(tb, cfg, speed, buffer, buffer_clock, count, onset, onset_clock, self._spread, streams)
        if run is None:
            log_post, selected = lp, lp.argmax(-1)
        else:
            log_post = torch.where(r1, lp, log_post)
            selected = torch.where(run, log_post.argmax(-1), selected)
        phase = self._phase(speed, elapsed, e1)
        mu, Sigma, n_cond, nis = self._conditioning(run, speed, phase, mu, Sigma, n_cond, nis, elapsed, buffer,
                                                    buffer_clock, count, onset, onset_clock, streams)
        phase_sel = phase.take(self._flat(selected, phase.shape[-1]))
        timeout = elapsed > self._max_duration[selected]
        ended = (phase_sel >= cfg.end_phase - 1e-6) | timeout
        if run is not None:
            ended = run & ended
        return speed, variance, log_post, selected, mu, Sigma, n_cond, nis, ended, phase

    def _phase(self, speed: Tensor, elapsed: Tensor, column: Tensor | None = None) -> Tensor:
        """``column``: ``elapsed[:, None]`` when the caller has it."""
        return (speed * (elapsed[:, None] if column is None else column) / self.tables.duration).clamp(0.0, 1.0)

    def _conditioning(self, run, speed, phase, mu, Sigma, n_cond, nis, elapsed, buffer, buffer_clock, count, onset,
                      onset_clock, streams=None):
        """Condition every model on each multiple of 5 % of its own progress crossed since the last step."""
        tb, cfg = self.tables, self.config
        T = tb.duration
        reached = (phase.detach() if phase.requires_grad else phase) / cfg.conditioning_every + 1e-9
        k_target = torch.floor(reached).long().clamp(max=cfg.n_conditioning)
        need = n_cond < k_target if run is None else run[:, None] & (n_cond < k_target)
        pairs = need.numel() >= 64 and not torch.jit.is_tracing()
        while bool(need.any()):  # about one step in ten: the bounds below are only computed then
            rho_sq = self.conditioning_noise
            last = (count - 1).to(speed.dtype)[:, None]
            first = torch.maximum(torch.ceil(onset)[:, None], last - self.capacity + 1)
            # the sample where model a's phase crossed (k * 5 %) under its current speed estimate
            speed_v = speed.detach() if speed.requires_grad else speed
            onset_v = onset.detach() if onset.requires_grad else onset
            t_k = (n_cond + 1).to(speed.dtype) * cfg.conditioning_every * T / speed_v.clamp_min(1e-6)
            at = torch.minimum(torch.maximum(onset_v[:, None] + (t_k * tb.rate).clamp(max=1e9), first), last)
            y_k, clk = read_buffer(buffer, buffer_clock, torch.round(at).long(), streams)  # (B, M, D), (B, M)
            t_obs = ((clk.to(speed.dtype) - onset_clock[:, None]) / tb.rate).clamp_min(0.0)
            s_k = (speed * t_obs / T).clamp(0.0, 1.0)
            if pairs:  # a large batch: only the (stream, model) pairs that need it (identical results)
                B, M, m = mu.shape
                idx = torch.nonzero(need.reshape(-1)).squeeze(-1)
                mu_p, Sigma_p, nis_p = condition_pairs(
                    tb, mu.reshape(-1, m).index_select(0, idx), Sigma.reshape(-1, m, m).index_select(0, idx),
                    s_k.reshape(-1).index_select(0, idx), y_k.reshape(B * M, -1).index_select(0, idx), rho_sq,
                    torch.remainder(idx, M))
                mu = mu.reshape(-1, m).index_copy(0, idx, mu_p).view(B, M, m)
                Sigma = Sigma.reshape(-1, m, m).index_copy(0, idx, Sigma_p).view(B, M, m, m)
                nis = nis.reshape(-1).index_copy(0, idx, nis_p).view(B, M)
            else:
                mu, Sigma, nis_k = condition_on(tb, mu, Sigma, s_k, y_k, rho_sq, need)
                nis = torch.where(need, nis_k, nis)
            n_cond = n_cond + need.long()
            need = n_cond < k_target if run is None else run[:, None] & (n_cond < k_target)
        return mu, Sigma, n_cond, nis

    def _output(self, valid, active, detected, ended, onset_clock, speed, elapsed, log_post, selected, mu, Sigma,
                nis, phase=None, one_active: bool | None = None) -> StepOutput:
        """The step's output; ``phase`` is the per-model phase when the motion stage computed it for all streams;
        ``one_active``: whether the only stream is in a motion (eager, one stream), else tested here."""
        tb = self.tables
        nan = float("nan")
        B, M, D = active.shape[0], tb.n_models, tb.n_joints
        if not (bool(active.any()) if one_active is None else one_active):  # every stream idle: nothing to predict
            f = dict(dtype=speed.dtype, device=speed.device)
            return StepOutput(
                active=active, detected=detected, ended=ended,
                onset=torch.full((B,), -1, dtype=torch.long, device=speed.device),
                onset_time=torch.full((B,), nan, **f), phase=torch.full((B, M), nan, **f),
                speed=torch.full((B, M), nan, **f), log_posterior=torch.full((B, M), nan, **f),
                selected=torch.full((B,), -1, dtype=torch.long, device=speed.device),
                mean=torch.full((B, D), nan, **f), std=torch.full((B, D), nan, **f), nis=torch.full((B,), nan, **f),
                valid_sample=valid,
            )
        phase = self._phase(speed, elapsed) if phase is None else phase
        flat = self._flat(selected, M)
        v_sel = speed.take(flat)
        s_f = v_sel * (elapsed + self.config.horizon) / tb.duration[selected]  # (the interpolation clamps it)
        mu_sel, Sigma_sel = self._selected(mu, Sigma, selected, flat)
        mean, var = predict_at(tb, mu_sel, Sigma_sel, selected, s_f)  # (B, D)
        nis = nis.take(flat)
        onset = torch.round(onset_clock).long()
        std = var.clamp_min(0).sqrt()
        if one_active or bool(active.all()):  # every stream inside a motion: the masks would select everything
            return StepOutput(active, detected, ended, onset, onset_clock, phase, speed, log_post, selected,
                              mean, std, nis, valid)
        a1 = active[:, None]
        # where with a scalar: one op per field instead of where + full_like
        return StepOutput(
            active=active,
            detected=detected,
            ended=ended,
            onset=torch.where(active, onset, -1),
            onset_time=torch.where(active, onset_clock, nan),
            phase=torch.where(a1, phase, nan),
            speed=torch.where(a1, speed, nan),
            log_posterior=torch.where(a1, log_post, nan),
            selected=torch.where(active, selected, -1),
            mean=torch.where(a1, mean, nan),
            std=torch.where(a1, std, nan),
            nis=torch.where(active, nis, nan),
            valid_sample=valid,
        )

    @staticmethod
    def _flat(selected: Tensor, M: int) -> Tensor:
        """Index of each stream's selected model in a flattened (B, M) tensor (``take``: one op per field)."""
        B = selected.shape[0]
        return selected if B == 1 else selected + torch.arange(B, device=selected.device) * M

    @staticmethod
    def _selected(mu: Tensor, Sigma: Tensor, selected: Tensor, flat: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``mu``, ``Sigma`` of each stream's selected model (one row gather each)."""
        B, M, m = mu.shape
        flat = MotionPredictor._flat(selected, M) if flat is None else flat
        mu_sel = torch.nn.functional.embedding(flat, mu.reshape(B * M, m))
        Sigma_sel = torch.nn.functional.embedding(flat, Sigma.reshape(B * M, m * m)).view(B, m, m)
        return mu_sel, Sigma_sel

    # ----- whole recordings and predictions --------------------------------------------------------------------
    def run(self, Y: Tensor, state: PredictorState | None = None, return_state: bool = False):
        """Run :meth:`step` over whole recordings and stack the outputs over time.

        Shape:
            Y: (B, T, D) -> StepOutput with fields (B, T, ...).
        """
        if Y.dim() != 3:
            raise ValueError(f"MotionPredictor.run expects (B, T, D) recordings, got shape {tuple(Y.shape)}")
        state = self.initial_state(Y.shape[0]) if state is None else state
        outputs = []
        for t in range(Y.shape[1]):
            out, state = self.step(Y[:, t], state)
            outputs.append(out)
        stacked = stack_outputs(outputs, 1)
        return (stacked, state) if return_state else stacked

    def forward(self, Y: Tensor) -> StepOutput:
        return self.run(Y)

    def predict(self, state: PredictorState, ahead: Tensor):
        """Distribution of the selected conditioned model at ``ahead`` seconds after the last sample.

        Returns:
            A ``torch.distributions`` object over the flattened (time-major) ``(T*D,)`` trajectory
            (low rank: ``H L`` factor plus the diagonal noise), batch ``(B,)``.

        Shape:
            ahead: (T,) or (B, T) seconds -> event (T*D,).
        """
        from torchmotion.functional.gaussian import marginal

        tb = self.tables
        B = state.clock.shape[0]
        ahead = torch.as_tensor(ahead, dtype=state.speed.dtype).expand(B, -1) if torch.as_tensor(ahead).dim() <= 1 \
            else torch.as_tensor(ahead, dtype=state.speed.dtype)
        sel = state.selected
        now = ((state.clock - 1).to(ahead.dtype) - state.onset_clock) / tb.rate
        v_sel = state.speed.gather(-1, sel[:, None])
        s = (v_sel * (now[:, None] + ahead) / tb.duration[sel][:, None]).clamp(0.0, 1.0)
        H, b = tb.interp_basis(s, sel[:, None])
        mu_sel, Sigma_sel = self._selected(state.mu, state.Sigma, sel)
        return marginal(H, b, mu_sel, Sigma_sel, tb.noise[sel])

    def predict_remaining(self, state: PredictorState, n_points: int = 50):
        """``(ahead (B, n_points) seconds, distribution)`` of the rest of the motion (up to phase 1)."""
        tb = self.tables
        sel = state.selected
        now = ((state.clock - 1).to(state.speed.dtype) - state.onset_clock) / tb.rate
        v_sel = state.speed.gather(-1, sel[:, None])[:, 0].clamp_min(1e-6)
        remaining = (tb.duration[sel] / v_sel - now).clamp_min(0.0)
        ahead = remaining[:, None] * torch.linspace(0, 1, n_points, dtype=now.dtype, device=now.device)
        return ahead, self.predict(state, ahead)
