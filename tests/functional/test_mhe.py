"""MHE of the phase speed: Gauss-Newton against a brute-force grid minimisation of the same objective."""

from __future__ import annotations

import numpy as np
import torch

from tests.functional.test_phase_filter import toy_mean
from torchmotion.functional.mhe import full_horizon_mhe, mhe_phase_speed


def objective_np(v, t, z, m, T, r, vbar, pbar):
    """The MHE objective on a grid of v (NumPy float64, vectorised over the grid)."""
    from tests.functional.test_phase_filter import AMPL

    s = v[:, None] * t[None, :] / T  # (G, K)
    mean = np.stack([np.sin(np.pi * s), 0.5 * (1 - np.cos(2 * np.pi * s))], -1) * AMPL[m]
    return (v - vbar) ** 2 / pbar + ((z[None] - mean) ** 2).sum((-2, -1)) / r


def test_mhe_matches_grid_minimum():
    torch.manual_seed(1)
    T = torch.tensor([1.5, 2.0], dtype=torch.float64)
    r = torch.tensor([4.0, 4.0], dtype=torch.float64)
    t = torch.linspace(0.3, 0.6, 10, dtype=torch.float64)
    s_true = 1.1 * t / 1.5
    z = toy_mean(torch.stack([s_true, s_true], -1))[0][:, 0] + 0.5 * torch.randn(10, 2, dtype=torch.float64)
    prior = torch.ones(2, dtype=torch.float64)
    v = mhe_phase_speed(t, z, torch.ones(10, dtype=torch.bool), toy_mean, T, r, prior, 0.0038691 * 10, tol=1e-10)
    for m in range(2):
        grid = np.linspace(0.3, float(T[m]) / 0.6, 20001)
        vals = objective_np(grid, t.numpy(), z.numpy(), m, float(T[m]), 4.0, 1.0, 0.0038691 * 10)
        assert abs(float(v[m]) - grid[int(np.argmin(vals))]) < 2e-3
    assert abs(float(v[0]) - 1.1) < 0.1


def test_mask_and_bound():
    T = torch.tensor([1.5, 1.5])
    t = torch.tensor([0.5, 1.0, 9.0])
    z = torch.tensor([[30.0, 5.0], [0.0, 0.0], [123.0, -4.0]])
    v = mhe_phase_speed(t, z, torch.tensor([True, True, False]), toy_mean, T, torch.tensor([1.0, 1.0]),
                        torch.ones(2), 1.0)
    assert torch.all(v * 1.0 / T <= 1 + 1e-6)  # bound from the last *unmasked* time
    assert torch.all(v > 0.5)


def test_full_horizon_equals_growing_horizons():
    torch.manual_seed(2)
    T = torch.tensor([1.5, 2.0], dtype=torch.float64)
    r = torch.tensor([9.0, 9.0], dtype=torch.float64)
    t = torch.arange(1, 41, dtype=torch.float64) / 40
    s = (0.9 * t / 1.5).clamp(max=1)
    z = toy_mean(torch.stack([s, s], -1))[0][:, 0] + torch.randn(40, 2, dtype=torch.float64)
    curve = full_horizon_mhe(t, z, toy_mean, T, r)
    assert curve.shape == (40, 2)
    for n in [5, 20, 39]:
        mask = torch.arange(40) <= n
        v = mhe_phase_speed(t, z, mask, toy_mean, T, r, torch.ones(2, dtype=torch.float64), 0.0038691)
        torch.testing.assert_close(curve[n], v, rtol=1e-5, atol=1e-5)
    assert abs(float(curve[-1, 0]) - 0.9) < 0.05
