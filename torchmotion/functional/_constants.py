"""Small constant tensors of the hot paths, made once per key: a Python scalar in ``torch.where`` costs a
conversion op on every call, and an identity rebuilt per call an allocation.

They are made outside inference mode, so that a graph recorded later may save them for backward (an inference
tensor may not be).
"""

from __future__ import annotations

from typing import Callable, TypeVar

import torch

__all__ = ["cached", "eye", "row_starts"]

T = TypeVar("T")

_CACHE: dict = {}


def cached(key: tuple, make: Callable[[], T]) -> T:
    """``make()`` the first time ``key`` is asked for (keys name their user: ``("eye", n, dtype, device)``), then
    the same object."""
    value = _CACHE.get(key)
    if value is None:
        with torch.inference_mode(False):
            value = _CACHE[key] = make()
    return value


def eye(n: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """A cached ``torch.eye(n)``."""
    return cached(("eye", n, dtype, device), lambda: torch.eye(n, dtype=dtype, device=device))


def row_starts(n: int, step: int, device: torch.device) -> torch.Tensor:
    """``torch.arange(n) * step`` (long) as a view of one cached tensor per ``(step, device)``, grown as needed:
    the first index of each of ``n`` rows of ``step`` entries, without two ops per call (in a trace, the two ops:
    a cached tensor would be frozen into it as a constant)."""
    if torch.jit.is_tracing():
        return torch.arange(n, device=device) * step
    key = ("row_starts", step, device)
    starts = _CACHE.get(key)
    if starts is None or starts.shape[0] < n:
        with torch.inference_mode(False):
            starts = _CACHE[key] = torch.arange(max(n, 1024), device=device) * step
    return starts[:n]
