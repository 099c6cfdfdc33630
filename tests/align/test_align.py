"""Warps, LTW, NLAAF, DBA and align_demos on small synthetic signals with known timing."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchmotion.align import align_demos, dba, local_time_warp, nlaaf, warp_from_params
from torchmotion.align.warp import gaussian_bases, invert_monotone, phase_grid, resample_along


def curve(s: torch.Tensor) -> torch.Tensor:
    """A two-joint motion on normalised time s in [0, 1] (two bumps of different shape)."""
    return torch.stack([60 * torch.sin(torch.pi * s) ** 2, 30 * torch.sin(2 * torch.pi * s) + 10 * s], -1)


def demo(n: int, a: float) -> torch.Tensor:
    """``curve`` executed with timing distortion ``h(u) = u + a sin(pi u) / pi`` (monotone for |a| < 1)."""
    u = torch.linspace(0, 1, n, dtype=torch.float64)
    return curve(u + a * torch.sin(torch.pi * u) / torch.pi)


def demo_set():
    return [demo(n, a) for n, a in [(90, 0.35), (120, -0.3), (70, 0.1), (100, -0.05), (110, 0.25)]]


def test_warps_are_strictly_monotone_and_pinned():
    theta = 3 * torch.randn(5, 8, dtype=torch.float64)
    w = warp_from_params(theta, 50)
    assert torch.all(w.diff(dim=-1) > 0)
    assert torch.equal(w[:, 0], torch.zeros(5, dtype=torch.float64))
    torch.testing.assert_close(w[:, -1], torch.ones(5, dtype=torch.float64))
    torch.testing.assert_close(warp_from_params(torch.zeros(2, 8, dtype=torch.float64), 50),
                               phase_grid(50).expand(2, -1))
    torch.testing.assert_close(gaussian_bases(phase_grid(30), 6).sum(-1), torch.ones(30, dtype=torch.float64))


def test_resample_and_invert_against_numpy():
    x = torch.randn(2, 40, 3, dtype=torch.float64)
    lengths = torch.tensor([40, 25])
    pos = torch.rand(2, 17, dtype=torch.float64)
    got = resample_along(x, lengths, pos)
    for b in range(2):
        grid = np.linspace(0, 1, int(lengths[b]))
        for d in range(3):
            want = np.interp(pos[b].numpy(), grid, x[b, : lengths[b], d].numpy())
            np.testing.assert_allclose(got[b, :, d].numpy(), want, rtol=1e-12, atol=1e-12)
    w = warp_from_params(torch.randn(3, 5, dtype=torch.float64), 60)
    s = torch.linspace(0, 1, 33, dtype=torch.float64)
    inv = invert_monotone(w, s)
    back = resample_along(w.unsqueeze(-1), torch.full((3,), 60), inv).squeeze(-1)
    torch.testing.assert_close(back, s.expand(3, -1), rtol=0, atol=1e-9)


@pytest.mark.parametrize("init", ["dtw", "linear"])
def test_ltw_recovers_a_known_warp(init):
    N = 80
    s = phase_grid(N)
    reference = curve(s)
    a = 0.3
    y = demo(150, a)  # y(u) = curve(h(u)): the warp onto the reference is h^{-1}
    u = torch.linspace(0, 1, 2001, dtype=torch.float64)
    h = u + a * torch.sin(torch.pi * u) / torch.pi
    true = torch.from_numpy(np.interp(s.numpy(), h.numpy(), u.numpy()))
    fit = local_time_warp([y], reference, n_steps=300, init=init)
    assert torch.all(fit.warps.diff(dim=-1) > 0)
    assert float((fit.warps[0] - true).abs().max()) < 0.02
    lin = resample_along(y.unsqueeze(0), torch.tensor([150]), s.unsqueeze(0))
    assert float(((fit.values - reference) ** 2).mean()) < 0.05 * float(((lin - reference) ** 2).mean())


def test_nlaaf_and_dba_templates_follow_the_mean_timing():
    demos = demo_set()
    N = 60
    for template in (nlaaf(demos, N), dba(demos, N)):
        assert template.shape == (N, 2)
        # the mean timing distortion is about zero, so the template is close to the undistorted curve
        err = (template - curve(phase_grid(N))).abs().amax(0)
        assert float(err[0]) < 6.0 and float(err[1]) < 6.0, err
    _, costs = dba(demos, N, n_iter=3, return_costs=True)
    assert all(b <= a + 1e-6 for a, b in zip(costs, costs[1:]))


@pytest.mark.parametrize("method", ["ltw_nlaaf", "dba", "linear"])
def test_align_demos_shapes_monotone_and_variance(method):
    demos = demo_set()
    out = align_demos(demos, rate=50.0, method=method, n_samples=60)
    assert out.values.shape == (5, 60, 2) and out.warps.shape == (5, 60) and out.template.shape == (60, 2)
    torch.testing.assert_close(out.durations, torch.tensor([89, 119, 69, 99, 109], dtype=torch.float64) / 50.0)
    assert torch.all(out.warps.diff(dim=-1) > 0)
    torch.testing.assert_close(out.values[:, 0], torch.stack([d[0] for d in demos]))
    torch.testing.assert_close(out.values[:, -1], torch.stack([d[-1] for d in demos]))
    linear = align_demos(demos, rate=50.0, method="linear", n_samples=60)
    var, var_lin = out.values.var(0).mean(), linear.values.var(0).mean()
    if method != "linear":
        assert var < 0.2 * var_lin, (float(var), float(var_lin))


def test_float32_demos_and_demonstration_objects():
    from torchmotion.data import Demonstration

    demos = [Demonstration(values=d.float(), times=torch.arange(len(d), dtype=torch.float64) / 50, label="x",
                           subject="s", trial="t", rate=50.0, joint_names=("a", "b"), phase=None) for d in demo_set()]
    out = align_demos(demos, rate=50.0, n_samples=40)
    assert out.values.dtype == torch.float32 and torch.all(out.warps.diff(dim=-1) > 0)


@pytest.mark.parametrize(
    "demos,kwargs,match",
    [
        ([], {}, "no demonstrations"),
        ([torch.randn(30, 2), torch.randn(30, 3)], {}, "joints"),
        ([torch.randn(30, 2), torch.randn(1, 2)], {}, "at least 2"),
        ([torch.randn(30, 2), torch.full((30, 2), float("nan"))], {}, "NaN"),
        ([torch.randn(30, 2)], {"method": "spline"}, "method"),
        ([torch.randn(30, 2), torch.ones(25, 2)], {}, "constant"),
        ([torch.randn(30, 2)], {"rate": 0.0}, "rate"),
        ([torch.randn(30, 2)], {"n_samples": 1}, "at least 2"),
    ],
)
def test_bad_input(demos, kwargs, match):
    kwargs = {"rate": 100.0, **kwargs}
    with pytest.raises(ValueError, match=match):
        align_demos(demos, **kwargs)
