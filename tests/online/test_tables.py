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
        # the intent's table: H mu + b and H L interpolated, equal to the products of the interpolated basis
        mean_f, W = tables.interp_prior_factor(s, torch.tensor(i))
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
        torch.testing.assert_close(tables.reference[i, :n], model.mean(s), atol=1e-3, rtol=0)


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
