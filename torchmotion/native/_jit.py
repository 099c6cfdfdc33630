"""The one numba import of the package: ``njit`` with on-disk caching, or None where numba is not installed."""

from __future__ import annotations

try:  # an optional extra: pip install torchmotion[fast]
    import numba as _numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    _numba = None

#: numba's version, None when it is not installed
NUMBA_VERSION = None if _numba is None else _numba.__version__


def njit(fn):
    """``numba.njit(cache=True)`` (compiled once per signature and machine, then loaded from ``__pycache__``); without
    numba the plain Python function (the kernels are then never dispatched to, but stay importable)."""
    if _numba is None:
        return fn
    # fastmath off: the kernels must follow IEEE order closely enough to match the torch reference to 1e-10
    return _numba.njit(cache=True, nogil=True)(fn)
