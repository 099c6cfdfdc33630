"""The former ``leave_one_out_scores`` prediction (before the one-eigendecomposition path), kept as the reference
of tests/models/test_calibration.py and ``benchmarks/bench_offline.py``: the latent conditioned on the past once per
candidate scale (Kalman update), then the per-sample marginal of each future sample. The leave-one-group-out loop
around it is the library's own (``leave_one_out_scores``)."""

from __future__ import annotations

import torch

from torchmotion.functional.conditioning import condition
from torchmotion.functional.gaussian import linear_gaussian_mean_var
from torchmotion.models.calibration import leave_one_out_scores


def kalman_predictive(sub, H_past, b_past, H_future, b_future, y_past, scales):
    """Mean ``(h, A, Tf, D)`` and variance of the held-out futures, one Kalman conditioning per scale."""
    noise = sub.noise_covariance * scales[:, None]  # (A, D)
    mu, Sigma, _ = condition(sub.prior_mean, sub.prior_covariance, H_past, b_past, noise, y_past[:, None])
    return linear_gaussian_mean_var(H_future, b_future, mu, Sigma, noise)


def reference_leave_one_out_scores(model, demos: torch.Tensor, durations: torch.Tensor | None, scales: torch.Tensor,
                                   split: float = 0.5, n_past: int = 10, n_future: int = 20,
                                   groups: list | None = None) -> torch.Tensor:
    """:func:`leave_one_out_scores` with the former per-scale conditioning.

    Shape:
        ``demos`` ``(n, N, D)``, ``scales`` ``(A,)``; returns ``(A,)``.
    """
    return leave_one_out_scores(model, demos, durations, scales, split, n_past, n_future, groups,
                                predictive=kalman_predictive)
