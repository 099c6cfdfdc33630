"""The former ``leave_one_out_scores`` (before the one-eigendecomposition path), kept verbatim as the reference of
tests/models/test_calibration.py and ``benchmarks/bench_offline.py``: the latent conditioned on the past once per
candidate scale (Kalman update), then the per-sample marginal of each future sample."""

from __future__ import annotations

import math

import torch

from torchmotion.functional.conditioning import condition
from torchmotion.functional.gaussian import linear_gaussian_mean_var
from torchmotion.models.calibration import _even


def reference_leave_one_out_scores(
    model,
    demos: torch.Tensor,
    durations: torch.Tensor | None,
    scales: torch.Tensor,
    split: float = 0.5,
    n_past: int = 10,
    n_future: int = 20,
    groups: list | None = None,
) -> torch.Tensor:
    """Summed leave-one-out predictive log-density of the futures for each candidate scale.

    ``groups`` (one label per demonstration, e.g. the subject) leaves a whole group out at a time, which
    also accounts for the spread between groups; by default each demonstration is its own group.

    Shape:
        ``demos`` ``(n, N, D)``, ``scales`` ``(A,)``; returns ``(A,)``.
    """
    model._require_fitted()
    if demos.dim() != 3 or demos.shape[-1] != model.n_joints:
        raise ValueError(
            f"calibrate_noise: demos {tuple(demos.shape)} must be (n, N, {model.n_joints}) for joints "
            f"{list(model.joint_names)}"
        )
    if torch.isnan(demos).any():
        raise ValueError("calibrate_noise: demos contain NaN; calibrate on complete demonstrations")
    n, N, _ = demos.shape
    if durations is None:
        durations = torch.full((n,), float(model.duration), dtype=torch.float64)
    grid = torch.linspace(0, 1, N, dtype=demos.dtype)
    samples = torch.arange(N)
    past = _even(samples[grid <= split], n_past)
    future = _even(samples[grid > split], n_future)
    if past.numel() == 0 or future.numel() == 0:
        raise ValueError(f"calibrate_noise: split={split} leaves no past or no future on a grid of {N} samples")
    durations = torch.as_tensor(durations, dtype=torch.float64).reshape(-1)
    if durations.shape != (n,):
        raise ValueError(f"calibrate_noise: {durations.numel()} durations for {n} demonstrations")
    scales = scales.to(demos.dtype)
    groups = list(range(n)) if groups is None else list(groups)
    if len(groups) != n:
        raise ValueError(f"calibrate_noise: {len(groups)} group labels for {n} demonstrations")
    total = torch.zeros_like(scales)
    for group in dict.fromkeys(groups):
        out = torch.tensor([g == group for g in groups])
        keep = (~out).nonzero().reshape(-1)
        if keep.numel() == 0:
            raise ValueError("calibrate_noise: leaving one group out leaves no demonstrations to fit")
        sub = type(model)(**model.config()).fit(
            demos[keep], durations[keep], model.joint_names, model.rate, **model._fit_options
        )
        Hp, bp = sub.basis(grid[past])
        Hf, bf = sub.basis(grid[future])
        noise = sub.noise_covariance * scales[:, None]  # (A, D)
        held = demos[out]  # (h, N, D), conditioned for all scales at once: (h, A, ...)
        mu, Sigma, _ = condition(sub.prior_mean, sub.prior_covariance, Hp, bp, noise, held[:, None, past])
        mean, var = linear_gaussian_mean_var(Hf, bf, mu, Sigma, noise)  # (h, A, F, D)
        y = held[:, None, future]
        total = total - 0.5 * (((y - mean) ** 2) / var + var.log() + math.log(2 * math.pi)).sum((0, -2, -1))
    return total
