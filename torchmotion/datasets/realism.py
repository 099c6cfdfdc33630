"""How alike two sets of squat recordings are: the statistics that calibrate :func:`~torchmotion.datasets.paper_like`.

Pure numpy functions on joint-angle arrays (degrees, one row per sample), shared by
``benchmarks/dataset_realism.py`` (which prints them for the real OpenCap squats and for ``paper_like``) and
``tests/datasets/test_dataset_realism.py``. Every statistic is defined here once, so the real and the synthetic
figures are measured the same way:

- **repetitions** (:func:`find_repetitions`): excursions of hip flexion more than 10 deg above standing (the
  recording's 5th percentile), at least 0.5 s long, widened on both sides for as long as the hip moves faster than
  15 deg/s (about 3x the velocity noise of the real files): the motion is *visible* from the first to the last
  sample of a repetition. The real files carry no labels, so this rule stands in for the labelled segments.
- **spread** (:func:`repetition_spread`): repetitions resampled to a common phase grid (time-normalised), the
  standard deviation over repetitions at every phase, averaged over the phase grid (one figure per joint).
- **white noise** (:func:`white_noise_std`): ``1.4826 * median|second difference| / sqrt(6)``: the second difference
  of white noise of std sigma has variance 6 sigma^2, the median ignores the few samples where the motion itself
  accelerates.
- **sway** (:func:`sway_std`): the standard deviation inside 0.25 s windows of the rests (the real rests last
  0.25-0.6 s, so longer windows would measure something the real files cannot show).
- **onset abruptness** (:func:`onset_abruptness`): the mean hip velocity over the first 50 ms of a repetition, in
  units of the standard deviation of the hip velocity over the whole repetition. A raised-cosine start (zero
  slope at the onset) reads about 0.05; the real visible onsets read about 0.2-0.4.
- **duration CV** (:func:`duration_cv`): standard deviation over mean of the repetition durations.

All standard deviations are population ones (``ddof=0``), as the figures quoted in issue 14.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = [
    "STANDING_PERCENTILE",
    "duration_cv",
    "find_repetitions",
    "onset_abruptness",
    "repetition_spread",
    "rests_between",
    "standing_level",
    "summarise",
    "sway_std",
    "time_normalise",
    "white_noise_std",
]

#: Percentile of a recording's hip flexion taken as its standing level.
STANDING_PERCENTILE = 5.0


def _as_2d(x) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    return a[:, None] if a.ndim == 1 else a


def standing_level(hip) -> float:
    """Standing hip flexion of one recording: its 5th percentile (rests are short in the real files)."""
    return float(np.percentile(np.asarray(hip, dtype=np.float64), STANDING_PERCENTILE))


def find_repetitions(hip, rate: float, above: float = 10.0, velocity: float = 15.0,
                     min_duration: float = 0.5) -> list[tuple[int, int]]:
    """Down-and-up repetitions of one recording from its hip flexion: ``[(start, end), ...]``, end exclusive.

    An excursion more than ``above`` deg over standing, widened backwards and forwards for as long as the hip
    rises into it (falls out of it) faster than ``velocity`` deg/s; excursions shorter than ``min_duration`` s
    are dropped (a recording cut mid-motion).

    Shape:
        hip ``(T,)``.
    """
    hip = np.asarray(hip, dtype=np.float64)
    if hip.ndim != 1 or len(hip) < 3:
        raise ValueError(f"find_repetitions: hip must be 1-D with at least 3 samples, got shape {hip.shape}")
    speed = np.gradient(hip) * rate
    high = np.concatenate([[0], (hip > standing_level(hip) + above).astype(np.int8), [0]])
    edges = np.flatnonzero(np.diff(high))
    spans = []
    for start, end in zip(edges[::2], edges[1::2]):
        while start > 0 and speed[start - 1] > velocity:
            start -= 1
        while end < len(hip) and speed[end] < -velocity:
            end += 1
        if end - start >= min_duration * rate and (not spans or start >= spans[-1][1]):
            spans.append((int(start), int(end)))
    return spans


def rests_between(spans: Sequence[tuple[int, int]]) -> list[tuple[int, int]]:
    """The gaps between consecutive repetitions (not the recording's lead-in and tail): ``[(start, end), ...]``."""
    return [(a_end, b_start) for (_, a_end), (b_start, _) in zip(spans, spans[1:])]


def time_normalise(pieces: Sequence, n: int = 101) -> np.ndarray:
    """Repetitions of different lengths resampled linearly onto ``n`` evenly spaced phases in [0, 1].

    Shape:
        pieces: each ``(T_i, D)`` (or ``(T_i,)``) -> ``(R, n, D)``.
    """
    grid = np.linspace(0.0, 1.0, n)
    out = []
    for piece in pieces:
        a = _as_2d(piece)
        if len(a) < 2:
            raise ValueError(f"time_normalise: a repetition needs at least 2 samples, got {len(a)}")
        phase = np.linspace(0.0, 1.0, len(a))
        out.append(np.stack([np.interp(grid, phase, a[:, d]) for d in range(a.shape[1])], axis=1))
    return np.stack(out)


def repetition_spread(normalised) -> np.ndarray:
    """Repetition-to-repetition spread: std over repetitions at each phase, averaged over the phases.

    Shape:
        normalised ``(R, n, D)`` -> ``(D,)``.
    """
    a = np.asarray(normalised, dtype=np.float64)
    if a.ndim != 3 or a.shape[0] < 2:
        raise ValueError(f"repetition_spread: expected (R >= 2, n, D) repetitions, got shape {a.shape}")
    return a.std(axis=0).mean(axis=0)


def white_noise_std(values) -> np.ndarray:
    """Robust white-noise level of a recording from its second differences (median, so motion barely counts).

    Shape:
        values ``(T, D)`` or ``(T,)`` -> ``(D,)``.
    """
    second = np.diff(_as_2d(values), n=2, axis=0)
    return 1.482602218505602 * np.median(np.abs(second), axis=0) / math.sqrt(6.0)


def sway_std(values, rests: Sequence[tuple[int, int]], rate: float, window: float = 0.25) -> np.ndarray:
    """Slow postural sway: the std about the mean inside every whole ``window``-s piece of the rests, averaged.

    NaN per joint when no rest holds a whole window.

    Shape:
        values ``(T, D)`` -> ``(D,)``.
    """
    a = _as_2d(values)
    width = int(round(window * rate))
    stds = [a[s:s + width].std(axis=0) for start, end in rests for s in range(start, end - width + 1, width)]
    return np.mean(stds, axis=0) if stds else np.full(a.shape[1], np.nan)


def onset_abruptness(hip, span: tuple[int, int], rate: float, window: float = 0.05) -> float:
    """Mean hip velocity over the first ``window`` s of a repetition, in units of its velocity's std over it.

    Shape:
        hip ``(T,)``; ``span = (start, end)`` indexes it.
    """
    start, end = span
    speed = np.gradient(np.asarray(hip, dtype=np.float64)) * rate
    first = speed[start:start + max(1, int(round(window * rate)))]
    return float(first.mean() / speed[start:end].std())


def duration_cv(durations) -> float:
    """Coefficient of variation (population std over mean) of repetition durations."""
    d = np.asarray(durations, dtype=np.float64)
    return float(d.std() / d.mean())


def summarise(trials: Sequence[tuple], rate: float, window: float = 0.05) -> dict:
    """The realism table of one set of recordings: every statistic above, per joint (arm elevation, hip flexion).

    Args:
        trials: ``(values, spans, subject)`` per recording: ``values (T, 2)`` arm elevation and hip flexion
            (degrees), ``spans`` its repetitions ``[(start, end), ...]`` (labelled, or :func:`find_repetitions`),
            ``subject`` any hashable name.
        rate: samples per second.

    Returns:
        ``within`` (mean over subjects of each subject's :func:`repetition_spread`, (2,)), ``across`` (the
        spread of every repetition pooled, (2,)), ``arm_peak_mean`` / ``arm_peak_std`` (the std within each
        subject, averaged) / ``arm_peak_std_pooled``, ``white_noise`` (2,), ``sway`` (2,), ``rests`` (every rest
        between repetitions, s), ``abruptness`` (every repetition's :func:`onset_abruptness`), ``durations`` (s),
        ``duration_cv``, ``repetitions``, ``subjects``.
    """
    by_subject: dict = {}
    peaks: dict = {}
    noise, sways, rests, abrupt, durations, pooled = [], [], [], [], [], []
    for values, spans, subject in trials:
        v = _as_2d(values)
        noise.append(white_noise_std(v))
        between = rests_between(spans)
        rests += [(end - start) / rate for start, end in between]
        sway = sway_std(v, between, rate)
        if not np.isnan(sway).any():
            sways.append(sway)
        for start, end in spans:
            by_subject.setdefault(subject, []).append(v[start:end])
            peaks.setdefault(subject, []).append(float(v[start:end, 0].max()))
            pooled.append(v[start:end])
            abrupt.append(onset_abruptness(v[:, 1], (start, end), rate, window))
            durations.append((end - start) / rate)
    several = [reps for reps in by_subject.values() if len(reps) >= 2]
    all_peaks = np.concatenate([np.asarray(p) for p in peaks.values()])
    return {
        "within": np.mean([repetition_spread(time_normalise(reps)) for reps in several], axis=0),
        "across": repetition_spread(time_normalise(pooled)),
        "arm_peak_mean": float(all_peaks.mean()),
        "arm_peak_std": float(np.mean([np.std(p) for p in peaks.values() if len(p) >= 2])),
        "arm_peak_std_pooled": float(all_peaks.std()),
        "white_noise": np.mean(noise, axis=0),
        "sway": np.mean(sways, axis=0) if sways else np.full(2, np.nan),
        "rests": np.asarray(rests),
        "abruptness": np.asarray(abrupt),
        "durations": np.asarray(durations),
        "duration_cv": duration_cv(durations),
        "repetitions": len(pooled),
        "subjects": len(by_subject),
    }
