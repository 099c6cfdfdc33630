"""Small synthetic aligned demonstrations for model tests (no dependence on other packages)."""

from __future__ import annotations

import pytest
import torch


def synthetic_demos(n=16, N=30, D=2, dtype=torch.float64, seed=0, noise=0.3):
    """Three smooth modes of variation with clear eigen-gaps, a mean motion and white noise: (n, N, D)."""
    g = torch.Generator().manual_seed(seed)
    s = torch.linspace(0, 1, N, dtype=torch.float64)
    scales = torch.tensor([3.0, 2.0, 1.0], dtype=torch.float64)
    latent = torch.randn(n, 3, generator=g, dtype=torch.float64) * scales
    modes = torch.stack(
        [torch.sin((k + 1) * 3.1 * s)[:, None] * torch.linspace(1.0, 0.4 - 0.3 * k, D, dtype=torch.float64)
         for k in range(3)], -1)  # (N, D, 3)
    mean = torch.stack([30 * torch.sin(torch.pi * s) + 5 * d for d in range(D)], -1)
    Y = torch.einsum("tdk,nk->ntd", modes, latent) + mean + noise * torch.randn(n, N, D, generator=g,
                                                                                  dtype=torch.float64)
    durations = 2.0 + 0.1 * torch.randn(n, generator=g, dtype=torch.float64)
    return Y.to(dtype), durations


JOINTS2 = ("hip_flexion_r", "knee_angle_r")


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Small-matrix LAPACK calls with OpenMP threads spin under CPU oversubscription (2 cores shared by many
    jobs: 5 ms per 2x2 Cholesky instead of 5 us); these tests run single-threaded and restore the setting."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
