"""The grid phase belief against a brute-force posterior computed from the models themselves."""

from __future__ import annotations

import math

import pytest
import torch

from tests.online.helpers import paper_like_database
from torchmotion.functional.phase_belief import (
    belief_evidence,
    belief_grid,
    belief_log_likelihood,
    belief_log_weights,
    belief_moments,
    belief_update,
    marginal_table,
)
from torchmotion.online.tables import ModelTables


def _brute_log_weights(models, rate, grid, Y, t):
    """Every grid point, every model, every sample in Python loops: eq. 4's diagonal evaluated by the model."""
    out = torch.zeros(len(models), grid.origin.shape[0], dtype=torch.float64)
    for a, model in enumerate(models):
        T = float(model.duration) * rate
        for g in range(grid.origin.shape[0]):
            total = float(grid.log_prior[g])
            for n in range(Y.shape[0]):
                s = min(max(float(grid.speed[g]) * (float(t[n]) - float(grid.origin[g])) / T, 0.0), 1.0)
                mean, var = model.predict_mean_var(torch.tensor([s], dtype=torch.float64))
                mean, var = mean[0].double(), var[0].double()
                total += float((-0.5 * ((Y[n] - mean) ** 2 / var + var.log() + math.log(2 * math.pi))).sum())
            out[a, g] = total
    return out


@pytest.fixture(scope="module")
def setup():
    data, db = paper_like_database("ppca")
    tables = ModelTables(db, 1001, torch.float64)
    demo = data.demonstrations(label="squat")[0]
    return data, db, tables, demo.values.double()


def test_prefix_equals_sum_of_updates_equals_brute_force(setup):
    data, db, tables, Y = setup
    grid = belief_grid(-6, 4, 2, 0.8, 1.2, 5, dtype=torch.float64)
    Yp, t = Y[10:40:3], torch.arange(10, 40, 3, dtype=torch.float64) - 12.0  # reference sample 12
    from_scratch = belief_log_weights(Yp[None], t[None], torch.ones(1, t.shape[0]), grid, tables.duration_samples,
                                      tables.belief_table)[0]
    recursive = grid.log_prior.expand(len(db.models), -1)
    for n in range(t.shape[0]):
        recursive = belief_update(recursive, Yp[n], t[n], grid, tables.duration_samples, tables.belief_table)
    torch.testing.assert_close(recursive, from_scratch, rtol=1e-10, atol=1e-8)
    brute = _brute_log_weights(db.models, db.rate, grid, Yp, t)
    # the tables interpolate linearly on 1001 phases: log-likelihoods within a few 1e-3 of the exact ones
    assert (from_scratch - brute).abs().max() < 2e-2 * (1 + brute.abs().max() * 1e-3)
    torch.testing.assert_close(torch.softmax(from_scratch, -1), torch.softmax(brute, -1), atol=2e-3, rtol=0)
    torch.testing.assert_close(belief_evidence(from_scratch), torch.logsumexp(brute, -1), atol=2e-2, rtol=0)


def test_batched_over_streams_equals_one_at_a_time(setup):
    _, db, tables, Y = setup
    grid = belief_grid(-10, 10, 5, 0.9, 1.1, 3, dtype=torch.float64)
    Ys = torch.stack([Y[0:20], Y[20:40], Y[40:60]])  # (3, 20, D)
    t = torch.stack([torch.arange(20.0), torch.arange(20.0) + 5, torch.arange(20.0) - 3]).double()
    keep = torch.ones(3, 20)
    keep[1, :4] = 0
    batched = belief_log_weights(Ys, t, keep, grid, tables.duration_samples, tables.belief_table, obs_weight=0.3)
    for b in range(3):
        k = keep[b].bool()
        one = belief_log_weights(Ys[b, k], t[b, k], torch.ones(int(k.sum())), grid, tables.duration_samples,
                                 tables.belief_table, obs_weight=0.3)
        torch.testing.assert_close(batched[b], one)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_chunked_log_likelihood_equals_the_whole_batch(setup, monkeypatch, dtype):
    """Many rows are computed in cache-sized chunks: per-row operations, so the same values and gradients (the
    chunks are cut and joined by slicing and torch.cat). Asserted to round-off, not bit for bit: a row's place in a
    vectorised kernel (SIMD lanes or the scalar tail) may round differently on other CPUs."""
    import torchmotion.functional.phase_belief as module

    _, db, tables, Y = setup
    grid = belief_grid(-40, 10, 2, 0.7, 1.4, 29, dtype=dtype)
    ys = Y[:100].to(dtype).view(4, 25, -1).clone().requires_grad_()  # 100 rows: 3 full chunks and a part
    t = (torch.arange(100, dtype=dtype) - 20.0).view(4, 25)
    table = tables.belief_table.to(dtype)
    chunked = belief_log_likelihood(ys, t, grid.origin, grid.speed, tables.duration_samples.to(dtype), table)
    (g_chunked,) = torch.autograd.grad(chunked.sum(), ys)
    monkeypatch.setattr(module, "_CHUNK_ROWS", 10**9)
    whole = belief_log_likelihood(ys, t, grid.origin, grid.speed, tables.duration_samples.to(dtype), table)
    (g_whole,) = torch.autograd.grad(whole.sum(), ys)
    assert chunked.shape == whole.shape == (4, 25, len(db.models), grid.origin.shape[0])
    torch.testing.assert_close(chunked, whole)
    torch.testing.assert_close(g_chunked, g_whole)


def test_belief_finds_a_shifted_origin_and_a_speed(setup):
    """A model's own mean played 12 samples after the reference at speed 1.1: the belief puts its mass there."""
    _, db, tables, _ = setup
    M = len(db.models)
    T = tables.duration_samples[0]
    grid = belief_grid(-20, 20, 2, 0.8, 1.3, 11, speed_variance=1.0, dtype=torch.float64)
    t = torch.arange(0.0, 120.0, dtype=torch.float64)
    s = (1.1 * (t - 12.0) / T).clamp(0, 1)
    Y = db.models[0].mean(s).double()
    logw = belief_log_weights(Y[None], t[None], torch.ones(1, t.shape[0]), grid, tables.duration_samples,
                              tables.belief_table)[0]
    origin, speed, var = belief_moments(logw, grid)
    assert abs(float(origin[0]) - 12.0) < 2.0 and abs(float(speed[0]) - 1.1) < 0.06
    assert float(var[0]) < 0.01
    assert M == 2 and int(belief_evidence(logw).argmax()) == 0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_dtypes_and_gradients(dtype):
    torch.manual_seed(0)
    M, N, D = 2, 11, 2
    mean = torch.randn(M, N, D, dtype=torch.float64)
    var = torch.rand(M, N, D, dtype=torch.float64) + 0.5
    table = marginal_table(mean, var).to(dtype)
    grid = belief_grid(-2, 2, 1, 0.9, 1.1, 3, dtype=dtype)
    y = torch.randn(4, D, dtype=dtype, requires_grad=True)
    t = torch.tensor([1.0, 3.0, 5.5, 9.0], dtype=dtype)
    dur = torch.tensor([8.0, 12.0], dtype=dtype)
    ll = belief_log_likelihood(y, t, grid.origin, grid.speed, dur, table)
    assert ll.dtype == dtype and ll.shape == (4, M, grid.origin.shape[0]) and bool(ll.isfinite().all())
    if dtype == torch.float64:
        table.requires_grad_(True)
        assert torch.autograd.gradcheck(lambda y_, tb: belief_log_likelihood(y_, t, grid.origin, grid.speed, dur, tb),
                                        (y, table))


def test_bad_grid_is_an_error():
    with pytest.raises(ValueError, match="origin_step"):
        belief_grid(0, 10, 0)
    with pytest.raises(ValueError, match="speed_min"):
        belief_grid(speed_min=0.0)


def test_marginal_log_likelihood_is_eq4_joint_density_of_the_model(setup):
    """The candidates' joint density from the tables against the model's own basis and the masked Woodbury density."""
    from torchmotion.functional.gaussian import psd_safe_cholesky
    from torchmotion.functional.intent import masked_linear_gaussian_log_prob
    from torchmotion.functional.phase_belief import belief_marginal_log_likelihood

    _, db, tb, Y = setup
    M, G, D, m = tb.n_models, tb.grid_size, tb.n_joints, tb.n_latent
    factor = tb.intent_factor.view(M, G + 1, D, m + 1)[:, :G]
    obs, t = Y[5:65:4], torch.arange(5.0, 65.0, 4, dtype=torch.float64) - 20.0
    keep = torch.ones(t.shape[0], dtype=torch.float64)
    keep[:3] = 0
    origin = torch.tensor([[-8.0, 0.0, 6.0], [-3.0, 2.0, 10.0]], dtype=torch.float64)
    speed = torch.tensor([[0.9, 1.0, 1.2], [1.05, 0.95, 1.0]], dtype=torch.float64)
    got = belief_marginal_log_likelihood(obs, t, keep, origin, speed, tb.duration_samples, factor,
                                         tb.noise.rsqrt(), tb.noise_log_norm)
    assert got.shape == (M, 3)
    for a, model in enumerate(db.models):
        L = psd_safe_cholesky(model.prior_covariance.double())
        for k in range(3):
            s = (speed[a, k] * (t - origin[a, k]) / tb.duration_samples[a]).clamp(0, 1)
            H, b = model.basis(s)
            want = masked_linear_gaussian_log_prob(obs, keep.bool(), H.double(), b.double(),
                                                   model.prior_mean.double(), L, model.observation_noise.double())
            torch.testing.assert_close(got[a, k], want, rtol=1e-4, atol=0.05)
