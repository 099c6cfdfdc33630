"""Observation-noise calibration by leave-one-demonstration-out predictive density.

Residual-based noise makes a model overconfident about the future of a new motion: the residual of a fit
to a demonstration says nothing about how far a new demonstration strays from the span of the training
ones. This picks the multiplier ``alpha`` of ``Sigma_y`` that best predicts each training demonstration's
future from its past, with that demonstration left out of the fit:

.. math::

    \\hat\\alpha = \\arg\\max_\\alpha \\sum_i \\sum_{t \\in \\text{future}} \\log \\mathcal N\\big(y_{i,t};\\,
    \\mu_{t \\mid \\text{past}_i}^{(-i)}(\\alpha),\\,
    \\operatorname{diag} \\Sigma_{t \\mid \\text{past}_i}^{(-i)}(\\alpha)\\big)

(the per-sample marginal density, the quantity the 95 % bands summarise), over a log-spaced grid of scales.
The past is ``n_past`` grid samples evenly in ``[0, split]`` (the paper conditions every 5 % of progress),
the future ``n_future`` samples evenly in ``(split, 1]``. Only the demonstrations passed in are used.

All candidate scales of one left-out fit share one eigendecomposition (:func:`future_given_past`): the
predictive of the future given the past is that of the joint Gaussian of ``(y_past, y_future)``, whose past
covariance ``A + alpha R`` (``A = H_p Sigma H_p^T``, ``R`` diagonal) whitens to ``R^{1/2} (A~ + alpha I) R^{1/2}``,
so after one symmetric eigendecomposition ``A~ = Q Lambda Q^T`` every scale costs only divisions by
``lambda_k + alpha``. Conditioning the latent once per scale (the former path: a ``T_p D x T_p D`` Cholesky and
dense ``(F, D, m) x (m, m)`` products per scale) took 6 s per left-out fit for a 24-channel ProMP.
"""

from __future__ import annotations

import math

import torch

__all__ = ["calibrate_noise_scale", "future_given_past", "leave_one_out_scores"]


def _even(indices: torch.Tensor, k: int) -> torch.Tensor:
    if indices.numel() <= k:
        return indices
    pick = torch.linspace(0, indices.numel() - 1, k).round().long()
    return indices[pick]


def future_given_past(
    mu: torch.Tensor,
    Sigma: torch.Tensor,
    H_past: torch.Tensor,
    b_past: torch.Tensor,
    H_future: torch.Tensor,
    b_future: torch.Tensor,
    noise: torch.Tensor,
    y_past: torch.Tensor,
    scales: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-sample predictive mean and variance of the future given the past, for every noise scale at once.

    ``x ~ N(mu, Sigma)``, ``y_t = H_t x + b_t + eps_t``, ``eps_t ~ N(0, alpha diag(noise))``: the same numbers as
    conditioning ``x`` on ``y_past`` with noise ``alpha * noise`` and evaluating
    :func:`~torchmotion.functional.gaussian.linear_gaussian_mean_var` at the future phases, for each ``alpha``
    (computed in float64 from one eigendecomposition of the whitened past covariance).

    Shape:
        ``mu`` ``(m,)``, ``Sigma`` ``(m, m)``, ``H_past`` ``(Tp, D, m)``, ``b_past`` ``(Tp, D)``, ``H_future``
        ``(Tf, D, m)``, ``b_future`` ``(Tf, D)``, ``noise`` ``(D,)``, ``y_past`` ``(h, Tp, D)``, ``scales``
        ``(A,)``; returns mean ``(h, A, Tf, D)`` and variance ``(A, Tf, D)``.
    """
    f64 = torch.float64
    Tf, D, m = H_future.shape
    Hp = H_past.to(f64).reshape(-1, m)  # (Tp D, m), time-major like y_past.reshape(h, -1)
    Hf = H_future.to(f64).reshape(-1, m)
    Sigma, mu, scales = Sigma.to(f64), mu.to(f64), scales.to(f64)
    r = noise.to(f64)
    r_past, r_future = r.repeat(H_past.shape[0]), r.repeat(Tf)
    w = r_past.rsqrt()
    HpS = Hp @ Sigma
    # whitened past covariance without noise, and the whitened past-future cross covariance
    lam, Q = torch.linalg.eigh(w[:, None] * (HpS @ Hp.mT) * w)
    lam = lam.clamp_min(0.0)  # PSD up to rounding
    Z = Q.mT @ (w[:, None] * (HpS @ Hf.mT))  # (Tp D, Tf D)
    innov = Q.mT @ (w * (y_past.to(f64).reshape(y_past.shape[0], -1) - Hp @ mu - b_past.to(f64).reshape(-1))).mT
    gain = 1.0 / (lam + scales[:, None])  # (A, Tp D)
    mean = (Hf @ mu + b_future.to(f64).reshape(-1)) + (innov.mT[:, None, :] * gain) @ Z  # (h, A, Tf D)
    var = ((Hf @ Sigma) * Hf).sum(-1) - gain @ (Z * Z) + scales[:, None] * r_future  # (A, Tf D)
    return mean.reshape(*mean.shape[:2], Tf, D), var.reshape(-1, Tf, D)


def leave_one_out_scores(
    model,
    demos: torch.Tensor,
    durations: torch.Tensor | None,
    scales: torch.Tensor,
    split: float = 0.5,
    n_past: int = 10,
    n_future: int = 20,
    groups: list | None = None,
    *,
    predictive=None,
) -> torch.Tensor:
    """Summed leave-one-out predictive log-density of the futures for each candidate scale.

    ``groups`` (one label per demonstration, e.g. the subject) leaves a whole group out at a time, which
    also accounts for the spread between groups; by default each demonstration is its own group.
    ``predictive(sub, H_past, b_past, H_future, b_future, y_past, scales) -> (mean, var)`` predicts the held-out
    futures from the left-out fit ``sub`` (default: :func:`future_given_past`, every scale from one
    eigendecomposition; the tests pass the former per-scale Kalman conditioning as the reference).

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
        held = demos[out]  # (h, N, D), predicted for all scales at once: (h, A, ...)
        if predictive is None:
            mean, var = future_given_past(sub.prior_mean, sub.prior_covariance, Hp, bp, Hf, bf,
                                          sub.noise_covariance, held[:, past], scales)
        else:
            mean, var = predictive(sub, Hp, bp, Hf, bf, held[:, past], scales)
        y = held[:, None, future].to(mean.dtype)
        score = -0.5 * (((y - mean) ** 2) / var + var.log() + math.log(2 * math.pi)).sum((0, -2, -1))
        total = total + score.to(total.dtype)
    return total


def calibrate_noise_scale(
    model,
    demos: torch.Tensor,
    durations: torch.Tensor | None = None,
    scales: torch.Tensor | None = None,
    split: float = 0.5,
    n_past: int = 10,
    n_future: int = 20,
    groups: list | None = None,
) -> torch.Tensor:
    """The noise scale maximising :func:`leave_one_out_scores` (default grid ``10^[-1, 4]``, 41 values).

    Args:
        model: a fitted model (its class, config and fit method are reused for each left-out refit).
        demos: the training demonstrations ``(n, N, D)`` (same grid as the fit). durations: their durations.
        scales: candidate scales. split, n_past, n_future: the past/future partition of the phase grid.
        groups: optional label per demonstration (e.g. subject): leave one group out instead of one demo.

    Returns:
        The chosen scale (0-dim tensor). ``model.calibration_`` holds ``(scales, scores)``.
    """
    if scales is None:
        scales = torch.logspace(-1, 4, 41, dtype=torch.float64)
    scores = leave_one_out_scores(model, demos, durations, scales, split, n_past, n_future, groups)
    model.calibration_ = (scales, scores)
    best = int(torch.argmax(scores))
    return scales[best].clone()
