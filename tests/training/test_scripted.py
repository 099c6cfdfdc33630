"""The TorchScript streaming step equals the eager MotionPredictor.step on the same streams."""

from __future__ import annotations

import math

import pytest
import torch

from torchmotion.cli import main


def _database(rate=25.0, N=50):
    from torchmotion.models import MotionDatabase

    g = torch.Generator().manual_seed(0)
    s = torch.linspace(0, 1, N, dtype=torch.float64)
    shapes = {"squat": torch.stack([100 * torch.sin(math.pi * s) ** 2, 120 * torch.sin(math.pi * s)], -1),
              "stoop": torch.stack([80 * torch.sin(math.pi * s) ** 2, 50 * torch.sin(math.pi * s) ** 3], -1)}
    bump = torch.sin(math.pi * s)[None, :, None]
    demos = {k: (v + torch.randn(10, 1, 2, generator=g, dtype=torch.float64) * 4 * bump
                 + torch.randn(10, N, 2, generator=g, dtype=torch.float64) * 0.5,
                 torch.full((10,), (N - 1) / rate, dtype=torch.float64)) for k, v in shapes.items()}
    return MotionDatabase.from_aligned(demos, model="ppca", joint_names=("hip", "arm"), rate=rate, n_latent=3), demos


def _play(x, speed):
    N = x.shape[0]
    idx = torch.linspace(0, N - 1, int((N - 1) / speed) + 1, dtype=torch.float64)
    lo = idx.floor().long().clamp(max=N - 2)
    w = (idx - lo)[:, None]
    return x[lo] * (1 - w) + x[lo + 1] * w


def _compare(module, eager, Y):
    state = eager.initial_state(Y.shape[0])
    flat = tuple(getattr(module, f"init_{name}") for name in state._fields)
    n, active = len(flat), 0
    for t in range(Y.shape[1]):
        out, state = eager.step(Y[:, t], state)
        res = module(Y[:, t], *flat)
        got, flat = res[:-n], res[-n:]
        for name, want, have in zip(out._fields, out, got):
            assert torch.equal(want.isnan(), have.isnan()) if want.is_floating_point() else True, (t, name)
            assert torch.allclose(want.nan_to_num(0), have.nan_to_num(0), atol=1e-9, rtol=1e-9) \
                if want.is_floating_point() else torch.equal(want, have), (t, name, want, have)
        for want, have in zip(state, flat):
            assert torch.allclose(want.double(), have.double(), atol=1e-9, equal_nan=True), t
        active += int(out.active.sum())
    return active


@pytest.mark.slow
def test_torchscript_step_equals_eager_step(tmp_path):
    from torchmotion.online import MotionPredictor, OnlineConfig
    from torchmotion.training.scripted import export_config, scripted_step

    db, demos = _database()
    config = OnlineConfig(conditioning_noise=0.004, noise_scale=1.5, window=20, every=5, conditioning_every=0.1)
    traced = scripted_step(db, config, batch_size=2, iekf_iterations=6)
    path = tmp_path / "step.pt"
    torch.jit.save(traced, str(path))
    loaded = torch.jit.load(str(path))  # torch alone: no torchmotion class in the file
    eager = MotionPredictor(db, export_config(config, iekf_iterations=6))
    rest = torch.zeros(25, 2, dtype=torch.float64)
    a, b = _play(demos["squat"][0][2], 1.2), _play(demos["stoop"][0][3], 1.1)
    one = torch.cat([rest, a, rest[:10], b, rest[:5]])
    Y = torch.stack([one, torch.cat([rest[:12], one[:-12]])]).to(eager.tables.prior_mean.dtype)
    Y[1, 40] = float("nan")  # a skipped sample in one stream only
    active = _compare(loaded, eager, Y)
    assert active > 80  # both motions were detected and followed in both streams


def test_export_torchscript_cli_from_a_database_file(tmp_path):
    db, _ = _database()
    src = tmp_path / "db.pt"
    db.save(src)
    out = tmp_path / "step.pt"
    assert main(["export", "--checkpoint", str(src), "--format", "torchscript", "--out", str(out)]) == 0
    extra = {"state_fields.txt": "", "joint_names.txt": "", "rate.txt": ""}
    module = torch.jit.load(str(out), _extra_files=extra)
    assert extra["joint_names.txt"].decode().split("\n") == ["hip", "arm"]
    assert float(extra["rate.txt"]) == 25.0
    assert "speed" in extra["state_fields.txt"].decode().split("\n")
    assert module.init_speed.shape == (1, 2)
