"""The native kernels' tests need numba (``pip install torchmotion[fast]``); without it they skip, saying so."""

from __future__ import annotations

import pytest

numba = pytest.importorskip("numba", reason="numba is not installed (pip install torchmotion[fast]): the native "
                                            "kernels are not used, and their tests skip")
