"""Numerical knobs as context managers (not YAML): Cholesky jitter and its retries, the native CPU step.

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
import os
import threading

import torch

__all__ = ["cholesky_jitter", "cholesky_max_tries", "native_step"]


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


class _Switch:
    """An on/off setting with a thread-local override (``with setting(False): ...``); ``value()`` reads it."""

    def __init__(self, default: bool) -> None:
        self._default = default
        self._local = threading.local()

    def value(self) -> bool:
        return getattr(self._local, "value", self._default)

    @contextlib.contextmanager
    def __call__(self, value: bool):
        previous = self.value()
        self._local.value = bool(value)
        try:
            yield self
        finally:
            self._local.value = previous


#: Whether :meth:`MotionPredictor.step <torchmotion.online.MotionPredictor.step>` may run its numba kernels
#: (``torchmotion.native``, installed by ``pip install torchmotion[fast]``) where they apply: no autograd, CPU, few
#: streams (see ``torchmotion.native.dispatch``). On unless the environment sets ``TORCHMOTION_NATIVE=0``; the torch
#: path stays the reference (``with settings.native_step(False):`` runs it).
native_step = _Switch(os.environ.get("TORCHMOTION_NATIVE", "1").strip().lower() not in ("0", "false", "no", "off"))
