"""The former LTW / NLAAF path, kept verbatim as the reference of the batched one (tests and
``benchmarks/bench_offline.py``): one DTW and one Python backtrack per demonstration for the initial warps,
then ``torch.optim.Adam`` on an autograd misfit."""

from __future__ import annotations

import torch

from torchmotion.align.ltw import LTWResult, dtw_warp, pad_demos
from torchmotion.align.nlaaf import resample_linear
from torchmotion.align.warp import invert_monotone, phase_grid, resample_along, warp_bases, warp_from_params


def reference_local_time_warp(demos, reference, n_bases=12, n_steps=150, lr=0.1, smoothness=1e-3, init="dtw"):
    values, lengths = pad_demos(demos)
    n, D = values.shape[0], values.shape[-1]
    if reference.ndim == 2:
        reference = reference.unsqueeze(0).expand(n, -1, -1)
    reference = reference.detach().to(values.dtype)
    N = reference.shape[1]
    scale = reference.reshape(-1, D).std(0).clamp_min(1e-6)
    theta = torch.zeros(n, n_bases, dtype=values.dtype)
    phi = warp_bases(N, n_bases, values.dtype)
    with torch.enable_grad():
        if init == "dtw":
            target = torch.stack([dtw_warp(reference[i], values[i, : lengths[i]]) for i in range(n)])
            theta = _fit(theta, lambda th: ((warp_from_params(th, N, phi) - target) ** 2).mean(-1) * 100.0, 100, lr)
        misfit = lambda th: (((resample_along(values, lengths, warp_from_params(th, N, phi)) - reference) / scale) ** 2  # noqa: E731
                             ).mean((-1, -2)) + smoothness * (th ** 2).mean(-1)
        theta = _fit(theta, misfit, n_steps, lr)
    with torch.no_grad():
        warps = warp_from_params(theta, N, phi)
        out = resample_along(values, lengths, warps)
        loss = (((out - reference) / scale) ** 2).mean((-1, -2))
    return LTWResult(warps=warps, values=out, loss=loss, params=theta)


def _fit(theta, loss_fn, n_steps, lr):
    theta = theta.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([theta], lr=lr)
    for _ in range(n_steps):
        opt.zero_grad()
        loss_fn(theta).sum().backward()
        opt.step()
    return theta.detach()


def reference_nlaaf(demos, n_samples=100, **ltw_options):
    items = list(resample_linear(demos, n_samples))
    weights = [1.0] * len(items)
    grid = phase_grid(n_samples, items[0].dtype)
    while len(items) > 1:
        pairs = len(items) // 2
        a = torch.stack(items[0 : 2 * pairs : 2])
        b = torch.stack(items[1 : 2 * pairs : 2])
        wa = torch.tensor(weights[0 : 2 * pairs : 2], dtype=a.dtype).view(-1, 1)
        wb = torch.tensor(weights[1 : 2 * pairs : 2], dtype=a.dtype).view(-1, 1)
        fit = reference_local_time_warp(b, a, **ltw_options)
        t = (wa * grid + wb * fit.warps) / (wa + wb)
        mean = (wa.unsqueeze(-1) * a + wb.unsqueeze(-1) * fit.values) / (wa + wb).unsqueeze(-1)
        at = invert_monotone(t, grid)
        lengths = torch.full((pairs,), n_samples, dtype=torch.long)
        merged = resample_along(mean, lengths, at)
        new_items = list(merged)
        new_weights = (wa + wb).flatten().tolist()
        if len(items) % 2:
            new_items.append(items[-1])
            new_weights.append(weights[-1])
        items, weights = new_items, new_weights
    return items[0]


def reference_align_ltw_nlaaf(demos, n_samples=100, **ltw_options):
    """``align_demos(demos, rate, "ltw_nlaaf")``'s values, warps and template by the former path."""
    template = reference_nlaaf(demos, n_samples, **ltw_options)
    fit = reference_local_time_warp(demos, template, **ltw_options)
    return fit.values, fit.warps, template
