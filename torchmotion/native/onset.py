"""The staggered SPRING rows' update of one idle sample (:func:`torchmotion.functional.staggered_dtw.staggered_update`,
its few-cells path) and the idle step around it, for a few streams.

Onset decisions compare costs with thresholds, so the rows must be the torch rows bit for bit, not to round-off:
every value torch materialises in the rows' dtype is rounded to it here too (written into an array of that dtype
before it is read again), the cumulative sum accumulates in float64 as torch's does for float32, and the running
minimum keeps the latest index on ties as ``torch.cummin``. For two joints the squared distance is one addition,
the same in any order (with more joints the order of torch's reduction is not specified: the dispatch leaves those
to torch).
"""

from __future__ import annotations

import math

import numpy as np

from torchmotion.native._jit import njit


@njit
def staggered_update_row(rows, start, y, index, reference, pad_cost, restart_cost, first_offset, big, out_rows,
                         out_start, d, c, arrive, arrive_start):
    """One stream's rows after the sample ``y`` with count index ``index``.

    Shape:
        rows, start, out_rows, out_start: (M, K, N + 1); y: (D,); reference: (D, M, N + 1); pad_cost: (M, N + 1);
        restart_cost, first_offset: (X, K); d, c, arrive: scratch (N + 1,) of the rows' dtype; arrive_start:
        scratch (N + 1,) of the starts' dtype.
    """
    M, K, N1 = rows.shape
    D = y.shape[0]
    X = restart_cost.shape[0]
    phase = index % X
    for a in range(M):
        for j in range(N1):
            diff = reference[0, a, j] - y[0]
            d[j] = diff * diff
            for e in range(1, D):
                diff = reference[e, a, j] - y[e]
                d[j] = d[j] + diff * diff
            d[j] = d[j] + pad_cost[a, j]
        acc = 0.0  # (float64: torch's cumsum accumulates float32 in double)
        for j in range(N1):
            acc += d[j]
            c[j] = acc
        for k in range(K):
            restart = restart_cost[phase, k]
            previous = max(rows[a, k, N1 - 1], restart)  # (the roll: column 0's diagonal predecessor wraps)
            previous_start = start[a, k, N1 - 1]
            for j in range(N1):
                here = max(rows[a, k, j], restart)
                diag = arrive[j] = previous + (d[j] + d[j])  # (rounded: arrive has the rows' dtype)
                diag = arrive[j]
                arrive[j] = here + d[j]
                vert = arrive[j]
                if diag <= vert:
                    arrive[j] = diag
                    arrive_start[j] = previous_start
                else:
                    arrive_start[j] = start[a, k, j]
                previous = here
                previous_start = start[a, k, j]
            arrive[0] = d[0]
            arrive_start[0] = first_offset[phase, k]
            best = math.inf
            arg = 0
            for j in range(N1):
                arrive[j] = arrive[j] - c[j]
                z = arrive[j]
                if z <= best:  # ties: the latest index, as torch.cummin
                    best = z
                    arg = j
                out_rows[a, k, j] = best + c[j]
                if out_rows[a, k, j] > big:
                    out_rows[a, k, j] = big
                out_start[a, k, j] = arrive_start[arg]


@njit
def idle_step(y, limit, active, every, lag, min_start, clock, count, buffer, buffer_clock, rows, row_start, reference,
              pad_cost, restart_cost, first_offset, big):
    """The step of ``B`` idle streams with valid samples at a sample that is not an onset check (``count + 1`` not a
    multiple of ``every``): the sample into the ring buffer, the rows advanced. Else (a stream in a motion, an
    invalid sample, a check due) status 1 and nothing done (the torch step runs).

    Returns:
        ``(status, (clock, count, buffer, buffer_clock, rows, row_start), output)`` (new arrays), ``output`` the idle
        step's ``(detected, ended, onset, onset_time, phase, speed, log_posterior, selected, mean, std, nis,
        valid_sample, motion_start)``: -1 and NaN, nothing detected or ended, every sample valid.

    ``lag`` > 0 (``onset_posture="relative"``): the rows read each sample less the stream's sample ``lag`` valid
    samples before, or at ``min_start`` where that is later (``MotionPredictor._posture_before``), the difference
    rounded to the samples' dtype as torch's.

    Shape:
        y: (B, D); active, min_start, clock, count: (B,); buffer: (B, C, D); buffer_clock: (B, C) int32; rows, row_start:
        (B, M, K, N + 1); the tables as :func:`staggered_update_row`'s.
    """
    B, D = y.shape
    C = buffer.shape[1]
    status = 0
    for s in range(B):
        if active[s] or (count[s] + 1) % every == 0:
            status = 1
        for e in range(D):
            if not abs(y[s, e]) <= limit:
                status = 1
    o_clock = clock + 1
    o_count = count + 1
    o_buffer = buffer.copy()
    o_buffer_clock = buffer_clock.copy()
    o_rows = np.empty_like(rows)
    o_start = np.empty_like(row_start)
    N1 = rows.shape[-1]
    d = np.empty(N1, rows.dtype)
    c = np.empty(N1, rows.dtype)
    arrive = np.empty(N1, rows.dtype)
    arrive_start = np.empty(N1, row_start.dtype)
    sample = np.empty(D, y.dtype)
    for s in range(B if status == 0 else 0):
        slot = count[s] % C
        for e in range(D):
            o_buffer[s, slot, e] = y[s, e]
        o_buffer_clock[s, slot] = clock[s]
        posture = max(count[s] - lag, min_start[s]) % C
        for e in range(D):
            sample[e] = y[s, e] - o_buffer[s, posture, e] if lag > 0 else y[s, e]
        staggered_update_row(rows[s], row_start[s], sample, count[s], reference, pad_cost, restart_cost, first_offset,
                             big, o_rows[s], o_start[s], d, c, arrive, arrive_start)
    M = reference.shape[1]
    nan = np.nan
    fill = np.empty(1, y.dtype)  # (NaN in the models' dtype)
    fill[0] = nan
    output = (np.zeros(B, np.bool_), np.zeros(B, np.bool_), np.full(B, -1, np.int64), np.full(B, nan),
              np.full((B, M), fill[0]), np.full((B, M), fill[0]), np.full((B, M), fill[0]), np.full(B, -1, np.int64),
              np.full((B, D), fill[0]), np.full((B, D), fill[0]), np.full(B, fill[0]), np.ones(B, np.bool_),
              np.full(B, nan))
    return status, (o_clock, o_count, o_buffer, o_buffer_clock, o_rows, o_start), output
