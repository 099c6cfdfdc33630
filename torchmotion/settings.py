"""Numerical knobs as context managers (not YAML): Cholesky jitter and its retries.

The jitter default depends on the dtype, because float32 needs a much larger diagonal nudge than
float64 before a nearly singular covariance factors.

>>> import torch
>>> from torchmotion import settings
>>> settings.cholesky_jitter.value(torch.float64)
1e-08
>>> with settings.cholesky_jitter(float32=1e-4):
...     settings.cholesky_jitter.value(torch.float32)
0.0001
"""

from __future__ import annotations

import contextlib
import threading

import torch

__all__ = ["cholesky_jitter", "cholesky_max_tries"]


class _DtypeValue:
    """A per-dtype setting with a thread-local override stack."""

    def __init__(self, float32: float, float64: float) -> None:
        self._defaults = {torch.float32: float32, torch.float64: float64}
        self._local = threading.local()

    def value(self, dtype: torch.dtype) -> float:
        stack = getattr(self._local, "stack", None)
        table = stack[-1] if stack else self._defaults
        return table.get(dtype, table[torch.float32])

    @contextlib.contextmanager
    def __call__(self, float32: float | None = None, float64: float | None = None):
        stack = getattr(self._local, "stack", None)
        if stack is None:
            stack = self._local.stack = []
        current = dict(stack[-1] if stack else self._defaults)
        if float32 is not None:
            current[torch.float32] = float32
        if float64 is not None:
            current[torch.float64] = float64
        stack.append(current)
        try:
            yield self
        finally:
            stack.pop()


class _IntValue:
    def __init__(self, default: int) -> None:
        self._default = default
        self._local = threading.local()

    def value(self) -> int:
        return getattr(self._local, "value", self._default)

    @contextlib.contextmanager
    def __call__(self, value: int):
        previous = self.value()
        self._local.value = value
        try:
            yield self
        finally:
            self._local.value = previous


#: Initial diagonal jitter for :func:`torchmotion.functional.psd_safe_cholesky`, relative to nothing (absolute).
cholesky_jitter = _DtypeValue(float32=1e-6, float64=1e-8)
#: How many times the jitter is multiplied by ten before giving up with ``NotPSDError``.
cholesky_max_tries = _IntValue(4)
