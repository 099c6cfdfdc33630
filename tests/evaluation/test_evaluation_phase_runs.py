"""IV-B benchmark curve: warm-started sequential full-horizon MHE equals functional.mhe.full_horizon_mhe."""

import math

import torch

from torchmotion.evaluation.experiments import RunState
from torchmotion.evaluation.config import load_config
from torchmotion.evaluation.phase_runs import _mhe_curves
from torchmotion.functional.mhe import full_horizon_mhe


def _mean_fn(s):
    m = torch.stack([40 * torch.sin(math.pi * s), 30 * s**2], -1)
    dm = torch.stack([40 * math.pi * torch.cos(math.pi * s), 60 * s], -1)
    return m, dm


def test_sequential_full_horizon_matches_batched():
    rate, T = 50.0, 40
    speed = torch.tensor([0.9, 1.15], dtype=torch.float64)
    t = torch.arange(T, dtype=torch.float64) / rate
    duration = torch.tensor([1.0], dtype=torch.float64)
    s = (speed[:, None] * t[None] / duration).clamp(0, 1)
    g = torch.Generator().manual_seed(0)
    Y = _mean_fn(s)[0] + 0.5 * torch.randn(2, T, 2, generator=g, dtype=torch.float64)
    mask = torch.ones(2, T, dtype=torch.bool)
    mask[1, 30:] = False  # a shorter run, padded
    elapsed = t[None].expand(2, -1)
    fs = {"v0": 1.0, "P0": 0.0038691, "R": torch.tensor([4.0], dtype=torch.float64)}
    state = RunState(load_config(None), {})
    fn = lambda x: _mean_fn(x.clamp(0, 1))  # noqa: E731
    mhe10, full = _mhe_curves(state, "ppca", Y, elapsed, mask, fn, duration, fs)
    ref = full_horizon_mhe(elapsed, Y, fn, duration, fs["R"], v0=1.0, P0=0.0038691, mask=mask, max_iter=200)[..., 0]
    assert torch.allclose(full[0], ref[0], atol=1e-5)
    assert torch.allclose(full[1, :30], ref[1, :30], atol=1e-5)
    assert mhe10.shape == (2, T) and state.timing["ppca"]["mhe10_estimate"][1] == T
    # the estimate approaches the true speeds by the end of the motion
    assert abs(float(full[0, -1]) - 0.9) < 0.05 and abs(float(full[1, 29]) - 1.15) < 0.05
