"""Natural cubic splines and linear interpolation against SciPy / NumPy in float64."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.interpolate import CubicSpline

from tests.models._data import one_thread  # noqa: F401  (autouse: single-threaded LAPACK)
from torchmotion.functional import cubic_spline_evaluate, linear_interpolate, natural_cubic_spline


@pytest.fixture
def table():
    g = np.random.default_rng(0)
    knots = np.sort(np.concatenate([[0.0, 1.0], g.uniform(0.05, 0.95, 9)]))
    values = g.normal(size=(11, 3))
    return knots, values


def test_cubic_spline_matches_scipy_natural(table):
    knots, values = table
    k, v = torch.from_numpy(knots), torch.from_numpy(values)
    s = torch.linspace(0, 1, 57, dtype=torch.float64).reshape(3, 19)
    got, dgot = cubic_spline_evaluate(k, v, natural_cubic_spline(k, v), s)
    ref = CubicSpline(knots, values, bc_type="natural")
    assert got.shape == (3, 19, 3)
    np.testing.assert_allclose(got.numpy(), ref(s.numpy()), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(dgot.numpy(), ref(s.numpy(), 1), rtol=1e-9, atol=1e-10)


def test_linear_interpolation_matches_numpy(table):
    knots, values = table
    s = np.linspace(0, 1, 41)
    got, dgot = linear_interpolate(torch.from_numpy(knots), torch.from_numpy(values), torch.from_numpy(s))
    want = np.stack([np.interp(s, knots, values[:, c]) for c in range(3)], -1)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-12, atol=1e-12)
    inner = (s > knots[1]) & (s < knots[2])
    np.testing.assert_allclose(dgot.numpy()[inner], np.broadcast_to((values[2] - values[1]) / (knots[2] - knots[1]),
                                                                   (inner.sum(), 3)), rtol=1e-10)


def test_spline_reproduces_straight_lines_exactly():
    k = torch.linspace(0, 1, 7, dtype=torch.float64)
    v = torch.stack([3 * k - 1, -2 * k], -1)
    s = torch.rand(20, dtype=torch.float64)
    val, d = cubic_spline_evaluate(k, v, natural_cubic_spline(k, v), s)
    torch.testing.assert_close(val, torch.stack([3 * s - 1, -2 * s], -1))
    torch.testing.assert_close(d, torch.tensor([3.0, -2.0], dtype=torch.float64).expand(20, 2))


@pytest.mark.parametrize("method", ["cubic", "linear"])
def test_stacked_tables_equal_each_table(method):
    k = torch.linspace(0, 1, 9, dtype=torch.float64)
    v = torch.randn(4, 9, 2, dtype=torch.float64)  # 4 tables (models)
    s = torch.rand(5, 4, 6, dtype=torch.float64)  # (B, M, T)

    def run(values, phases):
        if method == "cubic":
            return cubic_spline_evaluate(k, values, natural_cubic_spline(k, values), phases)
        return linear_interpolate(k, values, phases)

    val, d = run(v, s)
    assert val.shape == (5, 4, 6, 2)
    for j in range(4):
        vj, dj = run(v[j], s[:, j])
        torch.testing.assert_close(val[:, j], vj)
        torch.testing.assert_close(d[:, j], dj)


def test_float32_and_bad_tables():
    k = torch.linspace(0, 1, 5)
    v = torch.randn(5, 2)
    val, _ = cubic_spline_evaluate(k, v, natural_cubic_spline(k, v), torch.rand(3))
    assert val.dtype == torch.float32
    with pytest.raises(ValueError, match="knots"):
        natural_cubic_spline(k, torch.randn(4, 2))
    with pytest.raises(ValueError, match="strictly increasing"):
        natural_cubic_spline(torch.tensor([0.0, 0.5, 0.5, 1.0]), torch.randn(4, 1))
    with pytest.raises(ValueError, match="phases"):
        linear_interpolate(k, torch.randn(3, 5, 2), torch.rand(4, 2, 6))
