"""The batched alignment (one DTW for all pairs, vectorised backtracks, Adam on the closed-form gradient) against
the former per-demonstration path (tests/align/_reference.py) on paper_like squats.

Tolerances: in float64 the two paths do the same arithmetic up to rounding (warps to 1e-9 of a demonstration's
duration, values to 1e-6 deg on a range of ~150 deg; the DTW warps identical). float32 input is computed in
float64 by the new path and compared with the float64 reference to float32 rounding: the former float32 path
was not itself accurate to better than 3e-3 of a demonstration on 12 of these squats (0.03 on 40; Adam amplifies
the rounding of near-zero gradient components), against 3e-8 for the new one.
"""

from __future__ import annotations

import pytest
import torch

from tests.align._reference import _fit, reference_align_ltw_nlaaf, reference_local_time_warp
from torchmotion.align import align_demos, local_time_warp
from torchmotion.align.ltw import _adam_fit, dtw_warp, dtw_warps, pad_demos
from torchmotion.align.nlaaf import resample_linear
from torchmotion.align.warp import resample_along, warp_bases, warp_from_params


@pytest.fixture(scope="module")
def squats():
    from torchmotion.datasets import paper_like

    return [d.values for d in paper_like(seed=0).demonstrations(label="squat")]


def test_dtw_warps_equal_one_pair_at_a_time(squats):
    demos = [d.double() for d in squats[:20]]  # 20 >= the batched solver's anti-diagonal threshold
    values, lengths = pad_demos(demos)
    reference = resample_linear(demos, 60).mean(0)
    got = dtw_warps(reference.expand(len(demos), -1, -1), values, lengths)
    want = torch.stack([dtw_warp(reference, d) for d in demos])
    assert len(set(lengths.tolist())) > 5  # the padding is exercised
    torch.testing.assert_close(got, want, rtol=0, atol=1e-12)
    # a small batch (the row solver) and a demonstration shorter than the reference
    short = [demos[0][::4], demos[1]]
    values, lengths = pad_demos(short)
    got = dtw_warps(reference.expand(2, -1, -1), values, lengths)
    torch.testing.assert_close(got, torch.stack([dtw_warp(reference, d) for d in short]), rtol=0, atol=1e-12)


def test_closed_form_adam_equals_autograd_adam():
    g = torch.Generator().manual_seed(0)
    n, T, N, D, K = 5, 80, 50, 3, 12
    values = torch.randn(n, T, D, generator=g, dtype=torch.float64).cumsum(1)
    lengths = torch.tensor([80, 70, 60, 50, 80])
    reference = torch.randn(n, N, D, generator=g, dtype=torch.float64).cumsum(1)
    scale = reference.reshape(-1, D).std(0)
    phi = warp_bases(N, K, torch.float64)
    theta = 0.3 * torch.randn(n, K, generator=g, dtype=torch.float64)
    target = warp_from_params(0.3 * torch.randn(n, K, generator=g, dtype=torch.float64), N, phi)

    def misfit(th):
        out = resample_along(values, lengths, warp_from_params(th, N, phi))
        return (((out - reference) / scale) ** 2).mean((-1, -2)) + 1e-3 * (th ** 2).mean(-1)

    init = lambda th: ((warp_from_params(th, N, phi) - target) ** 2).mean(-1) * 100.0  # noqa: E731
    with torch.enable_grad():
        want_init, want_misfit = _fit(theta, init, 40, 0.1), _fit(theta, misfit, 40, 0.1)
    torch.testing.assert_close(_adam_fit(theta, phi, 40, 0.1, target=target), want_init, rtol=0, atol=1e-12)
    got = _adam_fit(theta, phi, 40, 0.1, values=values, lengths=lengths, reference=reference, scale=scale,
                    smoothness=1e-3)
    torch.testing.assert_close(got, want_misfit, rtol=0, atol=1e-12)


def test_local_time_warp_equals_the_former_path(squats):
    demos = [d.double() for d in squats[:24]]
    reference = resample_linear(demos, 100).mean(0)
    got, want = local_time_warp(demos, reference), reference_local_time_warp(demos, reference)
    torch.testing.assert_close(got.warps, want.warps, rtol=0, atol=1e-9)
    torch.testing.assert_close(got.values, want.values, rtol=0, atol=1e-6)
    torch.testing.assert_close(got.params, want.params, rtol=0, atol=1e-8)
    torch.testing.assert_close(got.loss, want.loss, rtol=1e-8, atol=0)


def test_align_demos_equals_the_former_path(squats):
    demos = [d.double() for d in squats[:21]]  # odd: a template waits a round
    got = align_demos(demos, 100.0, "ltw_nlaaf")
    values, warps, template = reference_align_ltw_nlaaf(demos)
    torch.testing.assert_close(got.template, template, rtol=0, atol=1e-7)
    torch.testing.assert_close(got.warps, warps, rtol=0, atol=1e-8)
    torch.testing.assert_close(got.values, values, rtol=0, atol=1e-5)


def test_float32_demonstrations_are_aligned_in_float64(squats):
    demos = squats[:12]
    assert demos[0].dtype == torch.float32
    got = align_demos(demos, 100.0, "ltw_nlaaf")
    assert got.values.dtype == got.warps.dtype == got.template.dtype == torch.float32
    values, warps, template = reference_align_ltw_nlaaf([d.double() for d in demos])
    torch.testing.assert_close(got.warps.double(), warps, rtol=0, atol=1e-6)
    torch.testing.assert_close(got.template.double(), template, rtol=1e-6, atol=1e-4)
    torch.testing.assert_close(got.values.double(), values, rtol=1e-6, atol=1e-4)
