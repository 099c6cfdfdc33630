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

``step`` is pure: it returns a new state and never modifies its input. Samples with NaN/inf, or with an angle
beyond :func:`sample_limit` (4.3e9 in float32: squares of such numbers overflow the sums of the step), are skipped
(flagged ``valid_sample=False``; only the input clock advances); a motion whose data stop ends at its timeout,
``max_duration_factor T_nom`` after the onset in stream time, flagged ``timed_out`` (the stream then idles until
data return). Bool and complex samples raise ``TypeError``. The noise parameters are ``self.params``
(:class:`~torchmotion.online.params.OnlineParameters`), so tuning backpropagates a prediction loss through ``step``.
"""

from __future__ import annotations

import functools
import math

import torch
from torch import Tensor, nn

from torchmotion.native.dispatch import native_prefix_belief, native_step
from torchmotion.functional.phase_belief import BeliefGrid, belief_grid, belief_log_weights, belief_moments
from torchmotion.online.config import OnlineConfig
from torchmotion.online.params import OnlineParameters
from torchmotion.online.onset import advance_idle_rows, detect_onset, init_rows, reset_rows
from torchmotion.online.motion import advance_motion, selected_posterior, step_output
from torchmotion.online.state import PredictorState, StepOutput, stack_outputs
from torchmotion.online.steps import read_buffer, spread_table
from torchmotion.online.tables import ModelTables
from torchmotion.online.units import check_stream_units

__all__ = ["MotionPredictor", "sample_limit"]


@functools.lru_cache(maxsize=None)
def sample_limit(dtype: torch.dtype) -> float:
    """The largest angle magnitude a step computes with in ``dtype``: ``finfo.max ** 0.25`` (4.3e9 in float32,
    1.2e77 in float64). The step sums squares of whitened samples (intent's Gram matrix, the onset costs); above
    ``sqrt(finfo.max)`` those overflow to inf and the posterior turns NaN, so a larger sample is skipped like inf,
    with room to spare for the sums and the noise scaling."""
    return float(torch.finfo(dtype).max) ** 0.25


def check_sample_dtype(y, where: str) -> None:
    """Joint angles are real numbers: a tensor of bool or complex samples raises ``TypeError`` (torch would turn
    them into floats, True as 1 degree, a complex number as its real part with only a warning)."""
    if not isinstance(y, Tensor):
        raise TypeError(f"{where} expects samples as a torch.Tensor of joint angles, got {type(y).__name__}")
    if y.dtype == torch.bool or y.is_complex():
        raise TypeError(f"{where} expects real joint angles (a floating-point or integer tensor), got dtype {y.dtype}")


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
        self.tables = ModelTables(database, self.config.grid_size, dtype,
                                  reference_lag=self.config.window if self.config.onset_posture == "relative" else 0)
        dtype = self.tables.prior_mean.dtype
        cfg = self.config
        # the noise parameters (online/params.py), starting at the config's values
        self.params = OnlineParameters.from_config(cfg, self.tables.rate, dtype)
        if cfg.observation_noise_scale != 1.0:
            with torch.no_grad():
                self.tables.set_noise_scale(float(cfg.observation_noise_scale))
        T = self.tables.duration
        self.capacity = int(math.ceil(cfg.max_duration_factor * float(T.max()) * self.rate)) + cfg.window + 2
        self.register_buffer("_slots", torch.arange(self.capacity), persistent=False)  # ring-buffer slot numbers
        self.register_buffer("_inverse_spread", self.tables.joint_spread.reciprocal(), persistent=False)
        self.register_buffer("_max_duration", cfg.max_duration_factor * T, persistent=False)  # motion timeout (s)
        # the intent's evenly spread samples for every span of the buffer (one gather per step)
        self.register_buffer("_spread", spread_table(self.capacity, cfg.max_intent_obs), persistent=False)
        # the phase belief's (origin, speed) grid, and the most samples before a detection that initialise it
        grid = belief_grid(cfg.belief_origin_min, cfg.belief_origin_max, cfg.belief_origin_step, cfg.belief_speed_min,
                           cfg.belief_speed_max, cfg.belief_n_speed, cfg.initial_speed, cfg.initial_variance,
                           dtype=dtype)
        if cfg.phase != "belief":  # no belief: an empty grid (the state's log_belief is (B, M, 0))
            grid = BeliefGrid(*(x[:0] for x in grid))
        self.register_buffer("_belief_origin", grid.origin, persistent=False)
        self.register_buffer("_belief_speed", grid.speed, persistent=False)
        self.register_buffer("_belief_log_prior", grid.log_prior, persistent=False)
        self.belief_prefix = int(math.ceil(max(0.0, -cfg.belief_origin_min))) + 2 * cfg.window + cfg.every + 2

    # ----- parameters (self.params: positive, GPyTorch-style raw parameters) -----------------------------------
    @property
    def process_noise(self) -> Tensor:
        """``Q`` per sample (what the IEKF adds each step; ``params.process_noise`` is per second)."""
        return self.params.process_noise_per_sample

    @property
    def noise_scale(self) -> Tensor:
        return self.params.noise_scale

    @property
    def conditioning_noise(self) -> Tensor:
        """``rho_cond^2``."""
        return self.params.conditioning_noise

    @property
    def gamma(self) -> Tensor:
        return self.params.gamma

    @property
    def initial_variance(self) -> Tensor:
        return self.params.initial_variance

    @property
    def belief_obs_weight(self) -> Tensor:
        return self.params.belief_obs_weight

    def refresh(self) -> None:
        """Rebuild what is precomputed from the parameters: the tables that hold ``Sigma_y`` (its scale) and the
        belief's speed prior (``P0``), from their current values, in the autograd graph when they require grad.

        The step reads the other parameters directly; these two enter tables made once, so after changing
        ``params.observation_noise_scale`` or ``params.initial_variance`` (an optimiser step, ``set_values``,
        ``load_state_dict``) call this before stepping. The tuning objective calls it at every forward.
        """
        p = self.params
        self.tables.set_noise_scale(p.observation_noise_scale)
        if self.config.phase == "belief":
            speed = self._belief_speed
            log_prior = -0.5 * (speed - self.config.initial_speed) ** 2 / p.initial_variance
            self._belief_log_prior = log_prior - torch.logsumexp(log_prior, 0)

    @property
    def belief_grid(self) -> BeliefGrid:
        """The phase belief's grid (empty unless ``config.phase == "belief"``)."""
        return BeliefGrid(self._belief_origin, self._belief_speed, self._belief_log_prior)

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
        c = dict(dtype=torch.float64, device=tb.prior_mean.device)  # absolute sample indices (see PredictorState)
        rows, row_start = init_rows(tb, cfg, B)
        return PredictorState(
            clock=torch.zeros(B, **i), count=torch.zeros(B, **i),
            buffer=torch.zeros(B, C, D, **f), buffer_clock=torch.zeros(B, C, dtype=torch.int32, device=f["device"]),
            rows=rows, row_start=row_start, min_start=torch.zeros(B, **i),
            active=torch.zeros(B, dtype=torch.bool, device=f["device"]),
            onset=torch.zeros(B, **c), onset_clock=torch.zeros(B, **c),
            speed=torch.full((B, M), cfg.initial_speed, **f), variance=torch.full((B, M), cfg.initial_variance, **f),
            log_posterior=tb.log_prior.expand(B, M).clone(), selected=torch.zeros(B, **i),
            mu=tb.prior_mean.expand(B, M, m).clone(), Sigma=tb.prior_covariance.expand(B, M, m, m).clone(),
            n_cond=torch.zeros(B, M, **i), nis=torch.full((B, M), float("nan"), **f),
            origin=torch.zeros(B, M, **f), log_belief=self._belief_log_prior.expand(B, M, -1).clone(),
        )

    def _check_input(self, y: Tensor) -> Tensor:
        check_sample_dtype(y, "MotionPredictor.step")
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
            y: the new sample of each stream (rows with NaN/inf or beyond :func:`sample_limit` are skipped and
                flagged).
            state: from :meth:`initial_state` or the previous step (not modified).

        Returns:
            ``(output, new_state)``.

        Shape:
            y: (B, D) -> output fields (B,), (B, M) or (B, D).
        """
        native = native_step(self, y, state)  # the numba kernels where they apply (torchmotion.native.dispatch)
        if native is not None:
            return native
        y = self._check_input(y)
        if y.shape[0] != state.clock.shape[0]:
            raise ValueError(f"batch of {y.shape[0]} samples for a state of {state.clock.shape[0]} streams")
        B = y.shape[0]
        # finite and not too large (NaN compares False; 2 ops where isfinite alone takes 4)
        valid = (y.abs() <= sample_limit(y.dtype)).all(-1)
        every_valid = bool(valid) if B == 1 else bool(valid.all())  # one element: bool() alone (one op less)
        # one stream (eager): its Python flags decide every test below (the traced step keeps the masked tests)
        one = B == 1 and not torch.jit.is_tracing()
        y, new = self._record(y, state, valid, every_valid)
        new, detected, now_active, rows_owned = self._onset_stage(y, state, new, valid, every_valid, one)
        new, ended, elapsed, phase = self._motion_stage(y, state, new, valid, every_valid, one, now_active)
        any_ended = bool(ended) if one else bool(ended.any())
        # (nothing ended: the all-False tensor says that no motion timed out either)
        timed_out = ended & (elapsed > self._max_duration.take(new.selected)) if any_ended else ended
        out = step_output(self, valid, new.active, detected, ended, new.onset_clock, new.speed, elapsed,
                          new.log_posterior, new.selected, new.mu, new.Sigma, new.nis, phase, now_active, timed_out,
                          new.origin)
        if any_ended:  # later matches must start after this motion
            rows, row_start = reset_rows(self.config, new.rows, new.row_start, ended, rows_owned)
            new = new._replace(min_start=torch.where(ended, new.count, new.min_start), rows=rows,
                               row_start=row_start, active=new.active & ~ended)
        return out, new

    def _record(self, y: Tensor, state: PredictorState, valid: Tensor,
                every_valid: bool) -> tuple[Tensor, PredictorState]:
        """The valid samples written into the ring buffers: ``(y, state)`` with the clocks and buffers advanced
        (``y`` with its invalid rows zeroed)."""
        B, C = y.shape[0], self.capacity
        index = state.count  # count index of this sample (when valid)
        if every_valid:  # the usual case: one out-of-place write per buffer, no masks
            at = (torch.arange(B, device=y.device), torch.remainder(index, C))
            buffer = torch.index_put(state.buffer, at, y)
            buffer_clock = torch.index_put(state.buffer_clock, at, state.clock.to(torch.int32))
            count = index + 1
        else:
            y = torch.where(valid[:, None], y, torch.zeros_like(y))
            write = (self._slots == torch.remainder(index, C)[:, None]) & valid[:, None]
            buffer = torch.where(write[..., None], y[:, None, :], state.buffer)
            buffer_clock = torch.where(write, state.clock[:, None].to(torch.int32), state.buffer_clock)
            count = state.count + valid.long()
        return y, state._replace(clock=state.clock + 1, count=count, buffer=buffer, buffer_clock=buffer_clock)

    def _onset_stage(self, y: Tensor, state: PredictorState, new: PredictorState, valid: Tensor, every_valid: bool,
                     one: bool) -> tuple[PredictorState, Tensor, bool | None, bool]:
        """Advance the onset rows of the idle streams; where the rule finds an onset, start a motion.

        Rows of active streams are not advanced (they are not needed: see ``min_start``).

        Returns:
            ``(new, detected, now_active, rows_owned)``: ``now_active`` is whether the only stream is inside a
            motion (one stream, eager; else None), ``rows_owned`` whether ``new.rows`` was made in this step.
        """
        tb, cfg = self.tables, self.config
        gamma = self.gamma if cfg.onset == "soft_dtw" else None
        index, count = state.count, new.count
        detected = torch.zeros_like(valid)
        any_detected, rows_owned = False, False
        if one:
            was_active = bool(state.active)
            idle, any_idle = valid, every_valid and not was_active
        else:
            idle = valid & ~state.active
            any_idle = bool(idle.any())
        if any_idle:
            sample = y if cfg.onset_posture == "absolute" else y - self._posture_before(new, index)
            # (the rows of streams inside a motion are read by nothing until reset_rows empties them: many
            # staggered streams get them back empty, written once instead of copied)
            rows, row_start, rows_owned = advance_idle_rows(tb, cfg, new.rows, new.row_start, sample, index, idle,
                                                            self._compact(idle), gamma,
                                                            None if one else state.active)
            new = new._replace(rows=rows, row_start=row_start)
            check = idle & (torch.remainder(count, cfg.every) == 0)
            if bool(check.any()):
                if cfg.onset_posture == "relative":  # no onset without motion (OnlineConfig.onset_min_displacement)
                    check = check & ((sample.abs() * self._inverse_spread).amax(-1) >= cfg.onset_min_displacement)
                dec = detect_onset(tb, cfg, rows, row_start, count, state.min_start, check, gamma)
                detected = dec.detected
                any_detected = bool(detected.any())
                if any_detected:
                    new = self._start_motions(y, state, new, dec)
        return new, detected, (was_active or any_detected) if one else None, rows_owned

    def _posture_before(self, new: PredictorState, index: Tensor) -> Tensor:
        """Each stream's sample ``window`` valid samples before count index ``index``, or its first sample since the
        stream started or its last motion ended (``min_start``) where that is later: the posture the onset rows
        measure displacement from (``onset_posture="relative"``). For a window that covers a motion's first
        samples it is the posture just before the motion.

        Shape:
            index: (B,) -> (B, D).
        """
        before = torch.maximum(index - self.config.window, new.min_start)
        samples, _ = read_buffer(new.buffer, new.buffer_clock, before[:, None])
        return samples[:, 0]

    def _start_motions(self, y: Tensor, state: PredictorState, new: PredictorState, dec) -> PredictorState:
        """The streams of ``dec.detected`` inside a new motion: onset, ``v0``, ``P0``, the priors."""
        tb, cfg = self.tables, self.config
        detected = dec.detected
        d1 = detected[:, None]
        speed0 = torch.full_like(new.speed, cfg.initial_speed)
        variance0 = self.initial_variance.expand_as(new.variance)
        if cfg.onset == "soft_dtw":  # fractional: the input clock less the samples since the start (float64)
            new_onset_clock = state.clock - (state.count - dec.start)
        else:  # exact input index of the start sample (gaps of NaN samples)
            _, clk = read_buffer(new.buffer, new.buffer_clock, dec.start.long()[:, None])
            new_onset_clock = clk[:, 0].to(torch.float64)
        origin0, log_belief0 = torch.zeros_like(new.origin), new.log_belief
        if cfg.phase == "belief":
            origin0, log_belief0, speed0, variance0 = self._initial_belief(state, new, dec, new_onset_clock,
                                                                           (speed0, variance0))
        return new._replace(
            active=new.active | detected,
            onset=torch.where(detected, dec.start, new.onset),
            onset_clock=torch.where(detected, new_onset_clock, new.onset_clock),
            speed=torch.where(d1, speed0, new.speed),
            variance=torch.where(d1, variance0, new.variance),
            origin=torch.where(d1, origin0, new.origin),
            log_belief=torch.where(d1[..., None], log_belief0, new.log_belief),
            log_posterior=torch.where(d1, tb.log_prior.expand_as(new.log_posterior), new.log_posterior),
            selected=torch.where(detected, dec.model, new.selected),
            mu=torch.where(d1[..., None], tb.prior_mean, new.mu),
            Sigma=torch.where(d1[..., None, None], tb.prior_covariance, new.Sigma),
            n_cond=torch.where(d1, torch.zeros_like(new.n_cond), new.n_cond),
            nis=torch.where(d1, torch.full_like(new.nis, float("nan")), new.nis),
        )

    def _initial_belief(self, state: PredictorState, new: PredictorState, dec, onset_clock: Tensor, prior):
        """The phase belief of the streams of ``dec.detected`` as their detection starts it: the grid's prior and
        the evidence of the buffered samples from the earliest origin on (after the last motion), up to the sample
        before this one (the motion stage then adds this one, as every later one). The other streams' rows hold
        the state's (they are not used).

        Returns:
            ``(origin, log_belief, speed, variance)`` (B, M), (B, M, G), (B, M), (B, M).
        """
        tb, cfg, grid = self.tables, self.config, self.belief_grid
        B = new.count.shape[0]
        rows = None if B == 1 else torch.nonzero(dec.detected).flatten()  # only those (each costs L M G D)

        def part(x):
            return x if rows is None else x.index_select(0, rows)

        L = self.belief_prefix
        count, start = part(new.count), part(dec.start)
        last = count - 2  # the sample before this one (count units)
        index = last[:, None] - torch.arange(L - 1, -1, -1, device=last.device)  # (b, L)
        first = torch.maximum(torch.ceil(start + cfg.belief_origin_min).long(), part(state.min_start))
        keep = (index >= first[:, None]) & (index >= count[:, None] - self.capacity) & (index >= 0)
        obs, clk = read_buffer(new.buffer, new.buffer_clock, index.clamp_min(0), rows)
        t = (clk - part(onset_clock)[:, None]).to(obs.dtype)  # input samples after the detected onset
        out = native_prefix_belief(self, obs, t, keep)  # the numba kernel where it applies (torchmotion.native)
        if out is None:
            w = self.belief_obs_weight
            log_belief = belief_log_weights(obs, t, keep, grid, tb.duration_samples, tb.belief_table,
                                            w if w.requires_grad else float(w))
            origin, speed, variance = belief_moments(log_belief, grid)
            out = (origin, log_belief, speed, variance)
        if rows is None:
            return out
        base = (new.origin, new.log_belief, *prior)
        return tuple(b.index_copy(0, rows, o) for b, o in zip(base, out))

    def _motion_stage(self, y: Tensor, state: PredictorState, new: PredictorState, valid: Tensor,
                      every_valid: bool, one: bool, now_active: bool | None):
        """Phase speed, intent and conditioning of the streams inside a motion (:func:`advance_motion`).

        Returns:
            ``(new, ended, elapsed, phase)``: ``phase`` is every stream's per-model phase (None when no stream
            ran: the output computes it).
        """
        # the difference of two absolute indices taken in float64 (exact), then the model's dtype
        elapsed = ((state.clock - new.onset_clock).to(y.dtype) / self.tables.rate).clamp_min(0.0)
        if one:
            run, any_run = new.active, every_valid and now_active
        else:
            run = new.active & valid
            any_run = bool(run.any())
        # a motion whose data stopped (NaN/inf samples) ends at the same timeout as one whose phase stalls, in
        # stream time: the skipped samples count (elapsed is taken on the input clock)
        gap_ended = None if every_valid or (one and not now_active) else \
            new.active & ~valid & (elapsed > self._max_duration.take(new.selected))
        if not any_run:
            return new, torch.zeros_like(valid) if gap_ended is None else gap_ended, elapsed, None
        carried = (new.speed, new.variance, new.log_posterior, new.selected, new.mu, new.Sigma, new.n_cond, new.nis,
                   new.origin, new.log_belief)
        inputs = (y, elapsed, new.buffer, new.buffer_clock, new.count, new.onset, new.onset_clock)
        # no stream to leave untouched: no masks (exactly what the masks would select); else a large batch with
        # many streams idle runs only the others (advance_motion gathers them)
        *carried, ended, phase = advance_motion(self, None if one or bool(run.all()) else run, *carried, *inputs,
                                                min_start=new.min_start)
        speed, variance, log_post, selected, mu, Sigma, n_cond, nis, origin, log_belief = carried
        new = new._replace(speed=speed, variance=variance, log_posterior=log_post, selected=selected, mu=mu,
                           Sigma=Sigma, n_cond=n_cond, nis=nis, origin=origin, log_belief=log_belief)
        return new, ended if gap_ended is None else ended | gap_ended, elapsed, phase

    @staticmethod
    def _compact(mask: Tensor) -> Tensor | None:
        """Indices of the streams in ``mask`` when they are few enough to be worth gathering, else None."""
        B = mask.shape[0]
        if B == 1:
            return None
        if int(mask.sum()) > 0.75 * B:
            return None
        return torch.nonzero(mask).flatten()

    # ----- whole recordings and predictions --------------------------------------------------------------------
    def run(self, Y: Tensor, state: PredictorState | None = None, return_state: bool = False):
        """Run :meth:`step` over whole recordings and stack the outputs over time.

        Shape:
            Y: (B, T, D) -> StepOutput with fields (B, T, ...).
        """
        check_sample_dtype(Y, "MotionPredictor.run")
        if Y.dim() != 3:
            raise ValueError(f"MotionPredictor.run expects (B, T, D) recordings, got shape {tuple(Y.shape)}")
        if Y.shape[-1] == self.tables.n_joints and state is None:  # a whole recording: are its units the database's?
            self.check_units(Y)
        state = self.initial_state(Y.shape[0]) if state is None else state
        outputs = []
        for t in range(Y.shape[1]):
            out, state = self.step(Y[:, t], state)
            outputs.append(out)
        stacked = stack_outputs(outputs, 1)
        return (stacked, state) if return_state else stacked

    def check_units(self, Y: Tensor) -> str | None:
        """Warn (``UnitsWarning``) when recordings ``Y`` (*B, T, D) do not look like they are in the database's units
        (:func:`~torchmotion.online.units.check_stream_units`; :meth:`run` does it for whole recordings, a live
        stream can call it on its first seconds); returns the message or None."""
        return check_stream_units(Y, self.tables, f"{type(self).__name__}.run")

    def forward(self, Y: Tensor) -> StepOutput:
        return self.run(Y)

    def predict(self, state: PredictorState, ahead: Tensor):
        """Distribution of the selected conditioned model at ``ahead`` seconds after the last sample.

        Returns:
            A ``torch.distributions`` object over the flattened (time-major) ``(T*D,)`` trajectory
            (low rank: ``H L`` factor plus the diagonal noise), batch ``(B,)``; with ``phase="belief"`` the mixture
            (``MixtureSameFamily``) of those over the belief's most probable points. With a band parameter
            (``OnlineConfig.band_*``) every component's covariance is widened per future sample (the means and the
            mixture weights stay).

        Shape:
            ahead: (T,) or (B, T) seconds -> event (T*D,).
        """
        from torchmotion.functional.gaussian import marginal

        tb = self.tables
        B = state.clock.shape[0]
        ahead = torch.as_tensor(ahead, dtype=state.speed.dtype, device=state.speed.device)
        ahead = ahead.expand(B, -1) if ahead.dim() <= 1 else ahead
        sel = state.selected
        now = (((state.clock - 1) - state.onset_clock).to(ahead.dtype) - state.origin.gather(-1, sel[:, None])[:, 0]) \
            / tb.rate
        v_sel = state.speed.gather(-1, sel[:, None])
        s = (v_sel * (now[:, None] + ahead) / tb.duration[sel][:, None]).clamp(0.0, 1.0)
        mu_sel, Sigma_sel = selected_posterior(state.mu, state.Sigma, sel)
        if self.config.phase == "belief" and state.log_belief.shape[-1]:
            dist = self._predict_belief(state, ahead, mu_sel, Sigma_sel)
        else:
            H, b = tb.interp_basis(s, sel[:, None])
            dist = marginal(H, b, mu_sel, Sigma_sel, tb.noise[sel])
        return self._widen(dist, (v_sel[:, 0] * now / tb.duration[sel]).clamp(0.0, 1.0), ahead)

    def _widen(self, dist, progress: Tensor, ahead: Tensor):
        """The forecast with the config's band parameter (:mod:`torchmotion.online.bands`); itself when none."""
        from torchmotion.online.bands import band_factor, inflate, is_identity

        cfg = self.config
        if is_identity(cfg.band_knots):
            return dist
        factor = band_factor(cfg.band_knots, cfg.band_scale, cfg.band_growth, progress, ahead)
        return inflate(dist, factor, self.tables.n_joints)

    def _predict_belief(self, state: PredictorState, ahead: Tensor, mu_sel: Tensor, Sigma_sel: Tensor):
        """The selected model's forecast as the mixture over its belief's ``belief_forecast_points`` most probable
        (origin, speed) points (weights renormalised over them), each the conditioned eq. 4 at its own phases:
        early, when the points disagree on the phase, the mixture is wide; late, when they agree, it is not."""
        from torch.distributions import Categorical, MixtureSameFamily

        from torchmotion.functional.gaussian import marginal

        tb, grid, sel = self.tables, self.belief_grid, state.selected
        K = max(1, min(int(self.config.belief_forecast_points), grid.origin.shape[0]))
        log_w = state.log_belief.gather(1, sel.view(-1, 1, 1).expand(-1, 1, state.log_belief.shape[-1]))[:, 0]
        top_w, top = log_w.topk(K, -1)  # (B, K)
        now = ((state.clock - 1) - state.onset_clock).to(ahead.dtype)  # samples since the detected onset
        t = now[:, None, None] + ahead[:, None, :] * tb.rate - grid.origin[top][..., None]  # (B, K, T)
        s = (grid.speed[top][..., None] * t / tb.duration_samples[sel][:, None, None]).clamp(0.0, 1.0)
        H, b = tb.interp_basis(s, sel[:, None, None])
        components = marginal(H, b, mu_sel[:, None], Sigma_sel[:, None], tb.noise[sel][:, None])
        return MixtureSameFamily(Categorical(logits=top_w), components, validate_args=False)

    def predict_remaining(self, state: PredictorState, n_points: int = 50):
        """``(ahead (B, n_points) seconds, distribution)`` of the rest of the motion (up to phase 1)."""
        tb = self.tables
        sel = state.selected
        now = (((state.clock - 1) - state.onset_clock).to(state.speed.dtype)
               - state.origin.gather(-1, sel[:, None])[:, 0]) / tb.rate
        v_sel = state.speed.gather(-1, sel[:, None])[:, 0].clamp_min(1e-6)
        remaining = (tb.duration[sel] / v_sel - now).clamp_min(0.0)
        ahead = remaining[:, None] * torch.linspace(0, 1, n_points, dtype=now.dtype, device=now.device)
        return ahead, self.predict(state, ahead)
