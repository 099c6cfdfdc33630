"""Noise calibration on data shaped like the study's: 95 % band coverage of held-out futures before/after."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchmotion.models import PPCA, ProMP

N = 40


def _aligned(demos):
    """Align by the synthetic data's true phase (linear interpolation onto the common grid)."""
    g = np.linspace(0, 1, N)
    return torch.tensor(np.stack([
        np.stack([np.interp(g, d.phase.numpy(), d.values[:, j].double().numpy()) for j in range(d.values.shape[1])], -1)
        for d in demos]))


@pytest.fixture(scope="module")
def squats():
    datasets = pytest.importorskip("torchmotion.datasets")
    ds = datasets.paper_like(seed=0)
    demos = ds.demonstrations(label="squat")
    test = [d for d in demos if d.subject in ("S7", "S8")]
    train = [d for d in demos if d.subject not in ("S7", "S8")]
    return ds.joint_names, train, _aligned(test)


def _coverage(model, Y):
    grid = torch.linspace(0, 1, N, dtype=torch.float64)
    past, future = torch.arange(0, 20, 2), torch.arange(21, N)
    hits = []
    for y in Y:
        cond, _ = model.condition(grid[past], y[past])
        mean, var = cond.predict_mean_var(grid[future])
        hits.append(((y[future] - mean).abs() < 1.96 * var.sqrt()).double().mean())
    return float(torch.stack(hits).mean())


@pytest.mark.parametrize("factory", [lambda: ProMP(n_basis=20), lambda: PPCA(n_latent=5)], ids=["promp", "ppca"])
def test_leave_one_subject_out_calibration_restores_band_coverage(squats, factory):
    joints, train, Yte = squats
    Ytr, dur = _aligned(train), torch.tensor([d.duration for d in train])
    model = factory().fit(Ytr, dur, joints, 100.0)
    before = _coverage(model, Yte)
    scale = model.calibrate_noise(Ytr, dur, groups=[d.subject for d in train])
    after = _coverage(model, Yte)
    print(f"{type(model).__name__}: {Ytr.shape[0]} training demos of 6 subjects, 95% band coverage of 2 held-out "
          f"subjects' futures {before:.3f} -> {after:.3f} (noise scale {float(scale):.3g}, leave-one-subject-out)")
    assert float(scale) > 1.0  # residual noise was overconfident
    assert abs(after - 0.95) < abs(before - 0.95)
    # One noise scale, chosen on six subjects, cannot make the bands exact for two others: subjects differ by
    # 1.6-1.7x one subject's repetition spread (paper_like's between-subject terms), which six estimate
    # roughly. Seed 0, S7+S8 held out: ProMP 0.595 -> 0.814, PPCA 0.638 -> 0.838; over the other held-out pairs
    # (S1+S2, S3+S4, S5+S6) the calibrated coverage runs 0.81-1.00.
    assert 0.8 <= after <= 0.995
    scales, scores = model.calibration_
    assert int(torch.argmax(scores)) == int(torch.argmin((scales - scale).abs()))


def test_leave_one_demo_out_calibration_moves_coverage_towards_nominal(squats):
    joints, train, Yte = squats
    train = [d for d in train if d.subject in ("S1", "S2", "S3")]
    Ytr, dur = _aligned(train), torch.tensor([d.duration for d in train])
    model = PPCA(n_latent=5).fit(Ytr, dur, joints, 100.0)
    before = _coverage(model, Yte)
    scale = model.calibrate_noise(Ytr, dur)
    after = _coverage(model, Yte)
    print(f"PPCA: {Ytr.shape[0]} training demos, 95% band coverage {before:.3f} -> {after:.3f} "
          f"(noise scale {float(scale):.3g}, leave-one-demonstration-out)")
    assert float(scale) > 1.0 and abs(after - 0.95) < abs(before - 0.95)


def test_calibration_input_errors(squats):
    joints, train, _ = squats
    Ytr, dur = _aligned(train[:12]), torch.tensor([d.duration for d in train[:12]])
    model = ProMP(n_basis=10).fit(Ytr, dur, joints, 100.0)
    with pytest.raises(ValueError, match="hip_flexion_r"):
        model.calibrate_noise(Ytr[..., :1], dur)
    with pytest.raises(ValueError, match="no past or no future"):
        model.calibrate_noise(Ytr, dur, split=1.0)
    with pytest.raises(ValueError, match="group labels"):
        model.calibrate_noise(Ytr, dur, groups=["S1"])
