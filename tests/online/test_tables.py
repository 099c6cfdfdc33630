"""Phase-grid tables with linear interpolation against exact evaluation through the models."""

from __future__ import annotations

import pytest
import torch

from tests.online.helpers import paper_like_database
from torchmotion.online import ModelTables


@pytest.mark.parametrize("kind", ["ppca", "promp"])
def test_tables_match_exact_basis(kind):
    _, database = paper_like_database(kind)
    tables = ModelTables(database, grid_size=1001)
    s = torch.rand(64, dtype=torch.float64)
    s[:2] = torch.tensor([0.0, 1.0], dtype=torch.float64)
    for i, model in enumerate(database.models):
        k = model.prior_mean.shape[-1]
        H, b, dH, db = tables.interp_basis(s, torch.tensor(i), derivative=True)
        He, be = model.basis(s)
        dHe, dbe = model.basis_derivative(s)
        # linear interpolation, h = 1/1000: values within 1e-4 of their range; derivatives of the cubic
        # splines (piecewise quadratic, jumps in the third derivative) within 0.5 %
        scale = He.abs().max()
        torch.testing.assert_close(H[..., :k], He, atol=1e-4 * scale, rtol=0)
        torch.testing.assert_close(b, be, atol=1e-4 * be.abs().max().clamp_min(1), rtol=0)
        assert torch.all(H[..., k:] == 0)
        torch.testing.assert_close(dH[..., :k], dHe, atol=5e-3 * dHe.abs().max(), rtol=0)
        torch.testing.assert_close(db, dbe, atol=5e-3 * dbe.abs().max().clamp_min(1), rtol=0)
        # the intent's table: R^-1/2 [H L | -(H mu + b)] interpolated, equal to the products of the interpolated
        # basis (model i at phases s: speed 1, s T rate samples after the onset)
        dt = (s * tables.duration[i] * tables.rate)[None]
        A = tables.interp_intent_factor(torch.ones(1, tables.n_models, dtype=s.dtype), dt, torch.ones_like(dt)[None])
        rs = tables.noise[i].rsqrt()[:, None]
        W, mean_f = A[0, i, ..., :-1] / rs, -A[0, i, ..., -1] / rs[:, 0]
        torch.testing.assert_close(mean_f, (H @ tables.prior_mean[i]) + b, atol=1e-9 * b.abs().max(), rtol=1e-9)
        torch.testing.assert_close(W, H @ tables.prior_scale_tril[i], atol=1e-9 * scale, rtol=1e-9)
        mean = tables.interp_mean(s[:, None].expand(-1, tables.n_models))[:, i]
        torch.testing.assert_close(mean[:, :2], model.mean(s), atol=1e-3, rtol=0)
        torch.testing.assert_close(mean[:, 2:], model.mean_derivative(s), atol=5e-3 * model.mean_derivative(s).abs().max(), rtol=0)
    torch.testing.assert_close(tables.duration, torch.stack([m.duration for m in database.models]).to(tables.duration))


def test_reference_is_the_mean_at_the_stream_rate():
    _, database = paper_like_database("ppca")
    tables = ModelTables(database)
    for i, model in enumerate(database.models):
        n = int(tables.reference_mask[i].sum())
        assert n == int(round(float(model.duration) * model.rate)) + 1
        s = torch.linspace(0, 1, n, dtype=torch.float64)
        # linear interpolation on the tables' grid (spacing h) is off by at most h^2/8 max|m''|; paper_like's abrupt
        # onset makes the mean bend hardest just after phase 0 (seed 0: bound 1.0-1.2e-3 deg, error up to 1.04e-3)
        fine = torch.linspace(0, 1, 20001, dtype=torch.float64)
        m = model.mean(fine)
        curvature = ((m[2:] - 2 * m[1:-1] + m[:-2]) / (fine[1] - fine[0]) ** 2).abs().amax(0)
        bound = curvature / (8 * (tables.grid_size - 1) ** 2)
        err = (tables.reference[i, :n] - model.mean(s)).abs().amax(0)
        assert (err <= 1.01 * bound + 1e-9).all(), (err, bound)


def test_spread_table_is_evenly_spread_by_span():
    """The predictor's per-span table of the intent's samples gives exactly evenly_spread's indices and mask."""
    from torchmotion.functional.intent import evenly_spread
    from torchmotion.online.steps import spread_table

    C, L = 97, 30
    table = spread_table(C, L)
    first = torch.randint(0, 1000, (C,), generator=torch.Generator().manual_seed(0))
    last = first + torch.arange(C)
    index, mask = evenly_spread(first, last, L)
    rows = table[last - first]
    assert torch.equal(first[:, None] + rows[:, :L], index) and torch.equal(rows[:, L:].bool(), mask)
    assert int(mask.sum(-1)[0]) == 1 and int(mask.sum(-1)[-1]) == L  # one sample at span 0, L at the longest


def _intent_reference(tables, config, speed, buffer, buffer_clock, count, onset, onset_clock):
    """The intent as the paper writes it: residuals and Woodbury factors from the interpolated basis, R^-1 applied
    to the (masked) Gram matrix of [W | r]."""
    from torchmotion.functional.intent import evenly_spread, intent_log_posterior, masked_residual_log_prob
    from torchmotion.online.steps import read_buffer

    C = buffer.shape[1]
    last = count - 1
    first = torch.maximum(torch.ceil(onset).long(), count - C).clamp_max(last)
    index, mask = evenly_spread(first, last, config.max_intent_obs)
    obs, clk = read_buffer(buffer, buffer_clock, index)
    t = ((clk.to(speed.dtype) - onset_clock[:, None]) / tables.rate).clamp_min(0.0)
    s = speed[..., None] * t[:, None] / tables.duration[:, None]
    H, b = tables.interp_basis(s, tables.model_index[:, None])  # (B, M, L, D, m), (B, M, L, D)
    mean = (H @ tables.prior_mean[:, None, :, None])[..., 0] + b
    W = H @ tables.prior_scale_tril[:, None]
    ll = masked_residual_log_prob(obs[:, None] - mean, mask[:, None], W, tables.noise)
    return intent_log_posterior(ll, tables.log_prior)


@pytest.mark.parametrize("kind", ["ppca", "promp"])
def test_intent_factor_table_gives_the_intent_and_its_gradient(kind):
    """The intent's table R^-1/2 [H L | -m] (interpolated by one embedding_bag, masked samples zero) gives the
    log-posterior and its gradient in the speeds of the separate interpolation of m and H L, for streams that
    saw from 1 to more than 30 samples, some with the phase past 1 (clamped)."""
    from torchmotion.online import OnlineConfig
    from torchmotion.online.steps import estimate_intent, spread_table

    _, database = paper_like_database(kind)
    tables = ModelTables(database)
    config = OnlineConfig()
    g = torch.Generator().manual_seed(4)
    B, C, M, D = 6, 80, tables.n_models, tables.n_joints
    count = torch.tensor([1, 2, 17, 45, 80, 200])
    onset = torch.tensor([0.0, 0.4, 3.0, 10.0, 2.0, 150.0], dtype=torch.float64)
    buffer = 30 * torch.randn(B, C, D, generator=g, dtype=torch.float64)
    # 4 input samples per buffered one (long gaps of NaN samples): the phases of the longest pass 1 (clamped)
    buffer_clock = 4 * torch.arange(C).expand(B, C)
    onset_clock = 4 * onset + 1.0
    speed = (0.6 + 0.8 * torch.rand(B, M, generator=g, dtype=torch.float64)).requires_grad_()
    phase_max = speed.max() * (4 * C - 1 - onset_clock.min()) / tables.rate / tables.duration.min()
    assert phase_max > 1
    ref = _intent_reference(tables, config, speed, buffer, buffer_clock, count, onset, onset_clock)
    for spread in (None, spread_table(C, config.max_intent_obs)):
        lp = estimate_intent(tables, config, speed, buffer, buffer_clock, count, onset, onset_clock, spread)
        torch.testing.assert_close(lp, ref, rtol=1e-10, atol=1e-9)
        weights = torch.randn(B, M, generator=g, dtype=torch.float64)
        grad, = torch.autograd.grad((lp * weights).sum(), speed)
        grad_ref, = torch.autograd.grad((ref * weights).sum(), speed, retain_graph=True)
        torch.testing.assert_close(grad, grad_ref, rtol=1e-8, atol=1e-8)
    # masked samples read nothing: their rows of the factor are exactly zero
    keep = torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64)[None, None].expand(1, 1, 3)
    A = tables.interp_intent_factor(speed[:1].detach(), torch.tensor([[3.0, 5.0, 9.0]], dtype=torch.float64), keep)
    assert A.shape == (1, M, 3, D, tables.n_latent + 1)
    assert torch.all(A[:, :, 1] == 0) and torch.all(A[:, :, 0].abs().sum(-1) > 0)


def test_row_starts_is_arange_times_step_for_any_length():
    """``row_starts`` (the cached ``arange(n) * step`` of flat_index and read_buffer) for lengths below, at and
    beyond the cached tensor's, made outside inference mode."""
    from torchmotion.functional._constants import row_starts
    from torchmotion.online.motion import flat_index

    for n in (3, 1024, 1500, 2, 4000):
        assert torch.equal(row_starts(n, 7, torch.device("cpu")), torch.arange(n) * 7)
    with torch.inference_mode():
        starts = row_starts(5000, 11, torch.device("cpu"))
    assert not starts.is_inference() and torch.equal(starts, torch.arange(5000) * 11)
    selected = torch.tensor([2, 0, 1, 1])
    assert torch.equal(flat_index(selected, 3), torch.tensor([2, 3, 7, 10]))
