"""Shared fixtures: where ../shared/data is, and a skip marker for tests that need it."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

REPO_ROOT = Path(__file__).resolve().parents[1]
#: The real recordings (read-only, see ../shared/data/README.md); TORCHMOTION_SHARED_DATA overrides.
SHARED_DATA = Path(os.environ.get("TORCHMOTION_SHARED_DATA", REPO_ROOT.parent / "shared" / "data"))

requires_shared_data = pytest.mark.skipif(
    not SHARED_DATA.is_dir(),
    reason=f"real recordings not found at {SHARED_DATA} (set TORCHMOTION_SHARED_DATA to their folder)",
)


@pytest.fixture
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real recordings not found at {SHARED_DATA}")
    return SHARED_DATA


# Small LAPACK calls on two OpenMP threads of a shared 2-core machine are orders of magnitude slower than
# on one (a 2x2 Cholesky took ~5 ms instead of microseconds): the suite runs single-threaded.
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _one_thread():
    """Each test starts on one intra-op thread, whatever a test before it set (most run many tiny tensor ops,
    where spinning threads only cost time)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
    yield
