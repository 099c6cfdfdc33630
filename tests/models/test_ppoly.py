"""The power-form spline tables equal the reference spline evaluation (values, derivatives, gradients)."""

from __future__ import annotations

import pytest
import torch

from tests.models._data import one_thread  # noqa: F401  (autouse: single-threaded LAPACK)
from torchmotion.functional.interpolation import cubic_spline_evaluate, linear_interpolate, natural_cubic_spline
from torchmotion.models._ppoly import SplineTable


def _tables(V, N, C, uniform, dtype, seed=0):
    g = torch.Generator().manual_seed(seed)
    if uniform:
        knots = torch.linspace(0, 1, N, dtype=torch.float64)
    else:
        knots = torch.cat([torch.zeros(1, dtype=torch.float64),
                           torch.rand(N - 1, generator=g, dtype=torch.float64).add(0.2).cumsum(0)])
        knots = knots / knots[-1]
    values = torch.randn(*V, N, C, generator=g, dtype=torch.float64)
    second = natural_cubic_spline(knots, values)
    return knots.to(dtype), values.to(dtype), second.to(dtype)


def _phases(knots, shape, seed=1):
    g = torch.Generator().manual_seed(seed)
    s = torch.rand(*shape, generator=g, dtype=torch.float64).to(knots.dtype)
    flat = s.reshape(-1)
    n = min(flat.numel(), knots.numel() + 2)
    flat[:n] = torch.cat([knots, torch.tensor([-0.01, 1.01], dtype=knots.dtype)])[:n]  # knots, ends, outside
    return s


@pytest.mark.parametrize("uniform", [True, False])
@pytest.mark.parametrize("V", [(), (3,)])
@pytest.mark.parametrize("cubic", [True, False])
def test_power_form_equals_reference_spline(uniform, V, cubic):
    knots, values, second = _tables(V, 9, 4, uniform, torch.float64)
    shape = (2, *V, 12) if V else (5, 7)
    s = _phases(knots, shape)
    table = SplineTable(knots, values, second if cubic else None)
    assert table.uniform == uniform
    got = table.evaluate(s, derivative=True)
    if cubic:
        want = cubic_spline_evaluate(knots, values, second, s, derivative=True)
    else:
        want = linear_interpolate(knots, values, s, derivative=True)
    inside = ((s > 0) & (s < 1)).unsqueeze(-1).expand_as(want[0])  # a kink is two-sided only inside
    torch.testing.assert_close(got[0], want[0], rtol=1e-12, atol=1e-12)
    if cubic:
        torch.testing.assert_close(got[1], want[1], rtol=1e-10, atol=1e-10)
    else:  # at a knot the piecewise-constant slope may come from either side
        on_knot = (s.unsqueeze(-1) == knots).any(-1).unsqueeze(-1).expand_as(want[1])
        keep = inside & ~on_knot
        torch.testing.assert_close(got[1][keep], want[1][keep], rtol=1e-12, atol=1e-12)
    assert table.evaluate(s, derivative=False)[1] is None


def test_power_form_float32_and_gradient_in_phase():
    knots, values, second = _tables((), 11, 3, True, torch.float32)
    s = _phases(knots, (40,))
    got = SplineTable(knots, values, second).evaluate(s, True)
    want = cubic_spline_evaluate(knots, values, second, s, True)
    assert got[0].dtype == torch.float32
    torch.testing.assert_close(got[0], want[0], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(got[1], want[1], rtol=1e-4, atol=1e-4)

    knots, values, second = _tables((2,), 8, 2, False, torch.float64)
    table = SplineTable(knots, values, second)
    s = torch.tensor([[[0.13, 0.52], [0.71, 0.33]]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda s: table.evaluate(s, True), (s,))
    value, slope = table.evaluate(s, True)
    (grad,) = torch.autograd.grad(value.sum(), s)
    torch.testing.assert_close(grad, slope.sum(-1))  # autograd through B agrees with the analytic slope


def test_ppca_rebuilds_the_power_form_when_its_tables_change():
    """Refits, in-place edits and loaded buffers all reach H(s): the cached conversion is never stale."""
    from tests.models._data import synthetic_demos
    from torchmotion.models import PPCA

    demos, durations = synthetic_demos()[:2]
    model = PPCA(3).fit(demos, durations, ("a", "b"), 100.0)
    s = torch.linspace(0, 1, 23, dtype=torch.float64)

    def reference(model):
        val, _ = cubic_spline_evaluate(model.knots, model.table, model.second, s, False)
        return val

    H, b = model.basis(s)
    torch.testing.assert_close(torch.cat([b, H.reshape(23, -1)], -1), reference(model), rtol=1e-12, atol=1e-12)
    model.table.mul_(2.0)  # in place
    model.second.mul_(2.0)
    H2, b2 = model.basis(s)
    torch.testing.assert_close(b2, 2 * b, rtol=1e-12, atol=1e-12)
    model.load_state_tensors({k: v.clone() * (3.0 if k in ("table", "second") else 1.0)
                              for k, v in model.state_tensors().items()}, model.joint_names, model.rate)
    H3, b3 = model.basis(s)
    torch.testing.assert_close(b3, 6 * b, rtol=1e-12, atol=1e-12)
    model.table.requires_grad_(True)  # tables taking gradients use the reference evaluation (no cached graph)
    H4, _ = model.basis(s)
    assert H4.requires_grad
