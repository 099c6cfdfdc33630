"""Every native kernel against its torch reference on random inputs.

float64: to 1e-10 relative (the same formulas, sums in another order: round-off, not bit for bit). float32: the
kernels read float32 inputs and compute in float64 (only their outputs are rounded to float32), where torch rounds
every intermediate to float32; so they are held to the torch reference run in float64 on the same float32 inputs,
to float32's last places (2e-6 relative).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

# the native kernels need numba (pip install torchmotion[fast]); without it they are never used and these tests skip
pytest.importorskip("numba", reason="numba is not installed (pip install torchmotion[fast]): the native kernels are "
                                    "not used, and their tests skip")

from tests.online.helpers import paper_like_database
from torchmotion.functional.conditioning import condition
from torchmotion.functional.phase_belief import (
    belief_evidence,
    belief_grid,
    belief_log_weights,
    belief_moments,
    belief_update,
    marginal_table,
)
from torchmotion.native.belief import (
    belief_log_weights_row,
    belief_moments_row,
    belief_update_row,
    phase_rate,
)
from torchmotion.native.conditioning import condition_one, interp_basis_row
from torchmotion.online.tables import ModelTables

TOL = {torch.float64: dict(rtol=1e-10, atol=1e-10), torch.float32: dict(rtol=2e-6, atol=1e-6)}


def up(x):
    """A float32 input as the float64 reference reads it (the same values)."""
    return x.double() if torch.is_tensor(x) and x.is_floating_point() else x
DTYPES = [torch.float64, torch.float32]


def _belief_inputs(dtype, seed=0, M=3, N=51, D=2):
    g = torch.Generator().manual_seed(seed)
    grid = belief_grid(dtype=dtype)
    mean = torch.randn(M, N, D, generator=g, dtype=torch.float64).cumsum(1) * 5
    var = 1.0 + torch.rand(M, N, D, generator=g, dtype=torch.float64) * 20
    table = marginal_table(mean, var).to(dtype)
    duration_samples = torch.tensor([180.0, 220.0, 150.0][:M], dtype=dtype)
    return g, grid, table, duration_samples


@pytest.mark.parametrize("dtype", DTYPES)
def test_belief_update_and_moments_equal_torch(dtype):
    g, grid, table, ds = _belief_inputs(dtype)
    M, G = table.shape[0], grid.origin.shape[0]
    rate = phase_rate(up(grid.speed), up(ds)).numpy()
    for trial in range(5):
        log_belief = (grid.log_prior + 30 * torch.randn(M, G, generator=g, dtype=torch.float64).to(dtype))
        y = (10 * torch.randn(2, generator=g, dtype=torch.float64)).to(dtype)
        t = float(torch.randint(-60, 300, (), generator=g))  # before the origins, inside, past the end
        grid64 = type(grid)(*(up(x) for x in grid))
        want = belief_update(up(log_belief)[None], up(y)[None], torch.tensor([t], dtype=torch.float64), grid64, up(ds),
                             up(table), 0.1)[0]
        got = np.empty((M, G), dtype=log_belief.numpy().dtype)
        belief_update_row(log_belief.numpy(), y.numpy(), t, grid.origin.numpy(), rate, table.numpy(), 0.1, got)
        torch.testing.assert_close(torch.from_numpy(got).double(), want, **TOL[dtype])

        lb = want.to(dtype)
        out = [np.empty(M, dtype=got.dtype) for _ in range(4)]
        belief_moments_row(lb.numpy(), grid.origin.numpy(), grid.speed.numpy(), *out)
        o, v, p = belief_moments(up(lb), grid64)
        for name, a, b in zip(("origin", "speed", "variance", "evidence"), out, (o, v, p, belief_evidence(up(lb)))):
            torch.testing.assert_close(torch.from_numpy(a).double(), b, **TOL[dtype],
                                       msg=lambda m, n=name: f"{n}: {m}")


def test_belief_moments_of_an_empty_model_are_nan_like_torch():
    grid = belief_grid(dtype=torch.float64)
    lb = torch.full((1, grid.origin.shape[0]), -math.inf, dtype=torch.float64)
    out = [np.empty(1) for _ in range(4)]
    belief_moments_row(lb.numpy(), grid.origin.numpy(), grid.speed.numpy(), *out)
    o, v, p = belief_moments(lb, grid)
    assert all(math.isnan(float(x)) for x in (o, v, p)) and all(math.isnan(a[0]) for a in out[:3])
    assert out[3][0] == float(belief_evidence(lb)) == -math.inf


@pytest.mark.parametrize("dtype", DTYPES)
def test_belief_log_weights_of_a_prefix_equal_torch(dtype):
    g, grid, table, ds = _belief_inputs(dtype, seed=1)
    L = 40
    obs = (10 * torch.randn(L, 2, generator=g, dtype=torch.float64)).to(dtype)
    t = torch.arange(L, dtype=dtype) - 20
    keep = torch.rand(L, generator=g) > 0.3
    grid64 = type(grid)(*(up(x) for x in grid))
    want = belief_log_weights(up(obs)[None], up(t)[None], keep[None], grid64, up(ds), up(table), 0.1)[0]
    got = np.empty(want.shape, dtype=obs.numpy().dtype)
    belief_log_weights_row(obs.numpy(), t.numpy(), keep.numpy(), grid.origin.numpy(),
                           phase_rate(up(grid.speed), up(ds)).numpy(), grid.log_prior.numpy(), table.numpy(), 0.1, got)
    torch.testing.assert_close(torch.from_numpy(got).double(), want, **TOL[dtype])


@pytest.fixture(scope="module")
def tables():
    _, db = paper_like_database("ppca", ("squat", "stoop", "lift_knee"))
    return ModelTables(db, 1001, torch.float64)


@pytest.mark.parametrize("dtype", DTYPES)
def test_interp_basis_equals_the_tables(tables, dtype):
    tb = tables.to(dtype)
    D, m = tb.n_joints, tb.n_latent
    g = torch.Generator().manual_seed(2)
    s = torch.cat([torch.rand(20, generator=g, dtype=torch.float64), torch.tensor([0.0, 1.0, -0.2, 1.3, 0.9995])])
    H, b = np.empty((D, m)), np.empty(D)
    hb = tb.hb.numpy()
    F = D * m
    for a in range(tb.n_models):
        for x in s.tolist():
            # the tables' interpolation, in float64 on the (float32) table
            want = tb._interp(up(tb.hb), torch.tensor(x, dtype=torch.float64), torch.tensor(a))
            interp_basis_row(hb, tb.grid_size, a, x, H, b)
            torch.testing.assert_close(torch.from_numpy(H), want[:F].view(D, m), **TOL[dtype])
            torch.testing.assert_close(torch.from_numpy(b), want[F:F + D], **TOL[dtype])
            if dtype == torch.float64:  # and the method the predictor calls
                want_H, want_b = tb.interp_basis(torch.tensor(x, dtype=dtype), torch.tensor(a))
                torch.testing.assert_close(torch.from_numpy(H), want_H, **TOL[dtype])


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("D,m", [(2, 5), (3, 4), (1, 6), (4, 2)])
def test_condition_one_equals_condition(dtype, D, m):
    """One sample of ``D`` joints on an ``m``-dimensional latent with process noise, against the torch update (its
    joint, sequential or information form, whichever it picks)."""
    g = torch.Generator().manual_seed(D * 10 + m)
    for trial in range(5):
        A = torch.randn(m, m, generator=g, dtype=torch.float64)
        Sigma = (A @ A.T + 0.1 * torch.eye(m, dtype=torch.float64)).to(dtype)
        mu = torch.randn(m, generator=g, dtype=torch.float64).to(dtype)
        H = torch.randn(D, m, generator=g, dtype=torch.float64).to(dtype)
        b = torch.randn(D, generator=g, dtype=torch.float64).to(dtype)
        noise = (0.5 + torch.rand(D, generator=g, dtype=torch.float64)).to(dtype)
        y = (3 * torch.randn(D, generator=g, dtype=torch.float64)).to(dtype)
        q = 1e-3
        want_mu, want_Sigma, want_nis = condition(up(mu), up(Sigma), up(H)[None], up(b)[None], up(noise), up(y)[None], q)
        mu_out, Sigma_out = np.empty(m), np.empty((m, m))
        nis, ok = condition_one(mu.numpy(), Sigma.numpy(), H.double().numpy(), b.double().numpy(), noise.numpy(),
                                y.numpy(), q, mu_out, Sigma_out, np.empty((D, m)), np.empty((D, D)),
                                np.empty((D, m + 1)))
        assert ok
        torch.testing.assert_close(torch.from_numpy(mu_out), want_mu, **TOL[dtype])
        torch.testing.assert_close(torch.from_numpy(Sigma_out), want_Sigma, **TOL[dtype])
        torch.testing.assert_close(torch.tensor(nis, dtype=torch.float64), want_nis, **TOL[dtype])


def test_condition_one_refuses_an_innovation_covariance_that_is_not_positive_definite():
    m, D = 3, 2
    nis, ok = condition_one(np.zeros(m), np.zeros((m, m)), np.zeros((D, m)), np.zeros(D), np.array([0.0, -1.0]),
                            np.ones(D), 0.0, np.empty(m), np.empty((m, m)), np.empty((D, m)), np.empty((D, D)),
                            np.empty((D, m + 1)))
    assert not ok and math.isnan(nis)
