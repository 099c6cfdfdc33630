"""Resampling a recording to a new rate: linear interpolation of values, index mapping of segments.

The functions here are pure and work on tensors; :meth:`torchmotion.data.Recording.resample` calls them.
"""

from __future__ import annotations

import math

import torch

__all__ = ["uniform_times", "interpolate_linear", "map_segment_indices"]

# Times that agree to within this fraction of a new sampling interval count as equal (float round-off).
_EPS = 1e-6


def uniform_times(start: float, stop: float, rate: float, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Times ``start + k / rate`` for every k that keeps them ``<= stop``.

    Args:
        start: first time, seconds.
        stop: last admissible time, seconds.
        rate: sampling rate, Hz (> 0).

    Returns:
        The new time axis.

    Shape:
        Output ``(T',)`` with ``T' = floor((stop - start) * rate) + 1``.
    """
    if not rate > 0 or not math.isfinite(rate):
        raise ValueError(f"rate must be a positive finite number of Hz, got {rate!r}")
    count = math.floor((stop - start) * rate + _EPS) + 1
    return start + torch.arange(count, dtype=torch.float64).to(dtype) / rate


def interpolate_linear(times: torch.Tensor, values: torch.Tensor, new_times: torch.Tensor) -> torch.Tensor:
    """Piecewise-linear interpolation of ``values`` sampled at ``times`` onto ``new_times``.

    New times outside ``[times[0], times[-1]]`` are clamped to the end values (no extrapolation).

    Args:
        times: strictly increasing sample times.
        values: samples, time along the first axis.
        new_times: where to evaluate.

    Returns:
        Interpolated values, same dtype as ``values``.

    Shape:
        ``times (T,)``, ``values (T, *D)``, ``new_times (T',)`` -> ``(T', *D)``.
    """
    if times.ndim != 1 or values.shape[0] != times.shape[0]:
        raise ValueError(f"times must be (T,) and values (T, ...); got {tuple(times.shape)} and {tuple(values.shape)}")
    if times.shape[0] == 1:
        return values.expand(new_times.shape[0], *values.shape[1:]).clone()
    t = times.to(torch.float64)
    q = new_times.to(torch.float64).clamp(t[0], t[-1])
    right = torch.searchsorted(t, q, right=True).clamp(1, t.shape[0] - 1)
    left = right - 1
    weight = ((q - t[left]) / (t[right] - t[left])).clamp(0.0, 1.0)
    weight = weight.reshape(-1, *([1] * (values.ndim - 1)))
    v = values.to(torch.float64)
    out = v[left] + weight * (v[right] - v[left])
    return out.to(values.dtype)


def map_segment_indices(
    times: torch.Tensor, start: int, end: int, new_start_time: float, rate: float, new_length: int
) -> tuple[int, int]:
    """Map a segment ``[start, end)`` of the old time axis onto a uniform new axis.

    The new segment holds every new sample whose time lies within the time span
    ``[times[start], times[end - 1]]`` of the old one (and at least one sample).

    Args:
        times: old time axis.
        start, end: old sample indices (slice convention).
        new_start_time: time of new sample 0.
        rate: new rate, Hz.
        new_length: number of new samples.

    Returns:
        ``(new_start, new_end)`` in slice convention.

    Shape:
        ``times (T,)``.
    """
    t_first = float(times[start]) - new_start_time
    t_last = float(times[end - 1]) - new_start_time
    new_start = min(max(math.ceil(t_first * rate - _EPS), 0), new_length - 1)
    new_end = min(math.floor(t_last * rate + _EPS) + 1, new_length)
    return new_start, max(new_end, new_start + 1)
