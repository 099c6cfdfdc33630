"""The predictor's state (fixed-size tensors: constant memory on endless streams) and its per-step output."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

__all__ = ["PredictorState", "StepOutput", "stack_outputs"]


class PredictorState(NamedTuple):
    """State of ``B`` independent streams; every field has a fixed shape (ring buffers).

    Attributes:
        clock: input samples seen (valid or not) (B,) long; the next sample has this index.
        count: valid samples seen (B,) long; index of the ring buffers.
        buffer: the last ``C`` valid samples, slot ``count % C`` (B, C, D).
        buffer_clock: input index of each buffered sample (B, C) int32 (half the traffic of int64 in the step's
            copy of the buffer; exact while ``clock < 2**31`` input samples, 248 days at 100 Hz).
        rows: onset DP rows, (B, M, X, N) (window), (B, M, N) (SPRING) or (B, M, X / every, N + 1) (staggered: the
            last column holds no path; its value records how many columns of the row may hold a live path, see
            ``torchmotion.functional.staggered_dtw``; a large batch's rows hold undefined memory past those columns,
            which only its own update and rule never read: take streams out with :meth:`select`).
        row_start: the start of each cell's best path, (B, M, N) long in count units (SPRING) or
            (B, M, X / every, N + 1) uint8 (staggered: the offset ``[0, X)`` from the row's last restart, an eighth of
            int64 starts' memory traffic; int16 from ``X > 256``); (B, 0) for window rows.
        min_start: earliest admissible onset (count units): the end of the last motion (B,) long.
        active: inside a motion (B,) bool.
        onset: onset in count units (fractional for soft-DTW) (B,) float64.
        onset_clock: onset in input-sample units (fractional for soft-DTW) (B,) float64.
            Both are absolute indices, float64 whatever the models' dtype: float32 holds integers exactly only to
            2**24 (46.6 h at 100 Hz); every time since the onset is a difference taken in float64, then cast.
        speed, variance: phase-speed posterior per model (B, M).
        log_posterior: intent (B, M). selected: the selected model (B,) long.
        mu, Sigma: latent posterior of every model, each conditioned at its own progress (B, M, m), (B, M, m, m).
        n_cond: conditioning observations used so far per model (B, M) long.
        nis: NIS of each model's last conditioning update (B, M).
        origin: each model's time origin in input samples after ``onset_clock`` (B, M): the phase belief's posterior
            mean (0 with ``phase="iekf_paper"``: the clock starts at the detected onset).
        log_belief: the phase belief's log-weights over its (origin, speed) grid (B, M, G); G = 0 without it.
    """

    clock: Tensor
    count: Tensor
    buffer: Tensor
    buffer_clock: Tensor
    rows: Tensor
    row_start: Tensor
    min_start: Tensor
    active: Tensor
    onset: Tensor
    onset_clock: Tensor
    speed: Tensor
    variance: Tensor
    log_posterior: Tensor
    selected: Tensor
    mu: Tensor
    Sigma: Tensor
    n_cond: Tensor
    nis: Tensor
    origin: Tensor
    log_belief: Tensor

    def select(self, index: Tensor | slice | int) -> "PredictorState":
        """The state of a subset of the streams.

        Its onset rows are defined on every cell: a large batch leaves cells its own update never reads undefined
        (``torchmotion.functional.staggered_live``), and a few streams go on with the update that reads whole rows.
        """
        from torchmotion.functional.staggered_live import defined_rows

        if isinstance(index, int):
            index = slice(index, index + 1)
        part = PredictorState(*(t[index] for t in self))
        return part._replace(rows=defined_rows(part.rows))

    @staticmethod
    def cat(states: list["PredictorState"]) -> "PredictorState":
        return PredictorState(*(torch.cat(ts, 0) for ts in zip(*states)))


class StepOutput(NamedTuple):
    """What one step says about each stream (fields batch-first; stacked over time by ``run``).

    Attributes:
        active: the sample belongs to a motion (B,) bool.
        detected: an onset was detected at this sample (B,) bool.
        ended: the motion ended at this sample (phase 1 or timeout: see ``timed_out``) (B,) bool.
        onset: input index of the current motion's onset, -1 when idle (B,) long.
        onset_time: the same as a float (fractional and differentiable for soft-DTW), NaN when idle (B,).
        phase, speed: per-model phase ``s`` and phase speed ``v`` (B, M), NaN when idle.
        log_posterior: intent ``log p(a | y)`` (B, M), NaN when idle.
        selected: the selected model (B,) long, -1 when idle.
        mean, std: predicted mean and std of the selected conditioned model ``horizon`` seconds ahead
            (B, D), NaN when idle.
        nis: NIS of the selected model's last conditioning update (B,), NaN when none.
        valid_sample: False where the input sample had NaN/inf or an angle beyond ``sample_limit(dtype)`` (4.3e9 in
            float32) and was skipped (B,) bool.
        timed_out: the motion ended at this sample by the timeout, ``max_duration_factor`` times the selected
            model's ``T_nom`` after its onset in stream time (skipped samples count), not by reaching the end phase:
            its data stopped (a gap of NaN/inf samples: ``valid_sample`` False) or its phase stalled (B,) bool.
        motion_start: when the selected model's motion started, input index (fractional), NaN when idle (B,): the
            phase belief's origin (``onset_time`` with ``phase="iekf_paper"``); the selected model's phase is
            ``speed (t - motion_start) / (rate T_nom)``.
    """

    active: Tensor
    detected: Tensor
    ended: Tensor
    onset: Tensor
    onset_time: Tensor
    phase: Tensor
    speed: Tensor
    log_posterior: Tensor
    selected: Tensor
    mean: Tensor
    std: Tensor
    nis: Tensor
    valid_sample: Tensor
    timed_out: Tensor
    motion_start: Tensor


def stack_outputs(outputs: list[StepOutput], dim: int = 1) -> StepOutput:
    """Stack per-step outputs along a new time axis (``(B, ...)`` -> ``(B, T, ...)``)."""
    return StepOutput(*(torch.stack(ts, dim) for ts in zip(*outputs)))
