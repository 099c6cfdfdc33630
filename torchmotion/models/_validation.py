"""Checks of training input shared by the models: one place for the error messages users see."""

from __future__ import annotations

from typing import Sequence

import torch

__all__ = ["validate_training_data", "validate_model_state"]


def validate_training_data(
    model_name: str,
    demos,
    durations,
    joint_names: Sequence[str],
    rate: float,
    mask=None,
    min_demos: int = 2,
    why_min: str = "",
) -> tuple[torch.Tensor, torch.Tensor, tuple[str, ...], float, torch.Tensor | None]:
    """Return ``(demos (n, N, D), durations (n,) float64, joint_names, rate, mask (n, N, D) bool or None)``.

    Missing samples (``mask`` False) are set to zero so they cannot leak NaN into sums.
    """
    if isinstance(demos, (list, tuple)):
        lengths = sorted({int(d.shape[0]) for d in demos})
        if len(lengths) > 1:
            raise ValueError(
                f"{model_name}.fit: demonstrations have different lengths {lengths}; align them onto a common "
                "phase grid first (torchmotion.align.align_demos)"
            )
        demos = torch.stack([torch.as_tensor(d) for d in demos])
    if not torch.is_tensor(demos) or demos.dim() != 3 or not demos.is_floating_point():
        raise ValueError(
            f"{model_name}.fit: demos must be a float tensor (n_demos, N, D), got "
            f"{type(demos).__name__} {tuple(getattr(demos, 'shape', ()))}"
        )
    n, N, D = demos.shape
    joint_names = tuple(str(j) for j in joint_names)
    if len(joint_names) != D:
        raise ValueError(f"{model_name}.fit: demos have {D} joints but joint_names lists {len(joint_names)}: "
                         f"{list(joint_names)}")
    if n < min_demos:
        raise ValueError(f"{model_name}.fit: {n} demonstrations are too few; need at least {min_demos}{why_min}")
    if N < 2:
        raise ValueError(f"{model_name}.fit: demonstrations need at least 2 samples on the phase grid, got {N}")
    durations = torch.as_tensor(durations, dtype=torch.float64).reshape(-1)
    if durations.shape != (n,) or not bool((durations > 0).all()) or not bool(torch.isfinite(durations).all()):
        raise ValueError(f"{model_name}.fit: durations must be {n} positive finite seconds, got {durations.tolist()}")
    if not (float(rate) > 0):
        raise ValueError(f"{model_name}.fit: rate must be a positive sampling rate in Hz, got {rate}")
    if mask is not None:
        mask = torch.as_tensor(mask, dtype=torch.bool)
        if mask.shape != demos.shape:
            raise ValueError(
                f"{model_name}.fit: mask {tuple(mask.shape)} must have the demos' shape {tuple(demos.shape)}"
            )
        bad = torch.isnan(demos) & mask
        if bad.any():
            raise ValueError(
                f"{model_name}.fit: NaN in samples marked observed (demos {_which(bad)}); set mask False there"
            )
        if not mask.any(0).all():
            raise ValueError(f"{model_name}.fit: some (phase, joint) entries are missing in every demonstration")
        demos = torch.where(mask, demos, torch.zeros((), dtype=demos.dtype))
    elif torch.isnan(demos).any():
        raise ValueError(
            f"{model_name}.fit: NaN in demos {_which(torch.isnan(demos))}; pass mask= (observed=True) with "
            "method='em' for missing samples"
        )
    if torch.isinf(demos).any():
        raise ValueError(f"{model_name}.fit: infinite values in demos {_which(torch.isinf(demos))}")
    return demos, durations, joint_names, float(rate), mask


def _which(bad: torch.Tensor) -> list[int]:
    return bad.reshape(bad.shape[0], -1).any(-1).nonzero().reshape(-1)[:10].tolist()


def validate_model_state(model, where: str) -> None:
    """Check a loaded model's tensors before anything runs on them; ``ValueError`` starting with ``where``.

    Refused, naming the field: a tensor that is not floating point or not of the model's dtype, a shape that does
    not fit the model (:meth:`TrajectoryModel._state_shapes`), NaN or inf (with the count of bad values), a
    duration or noise scale that is not > 0, a noise variance that is not > 0, and a prior covariance that is not
    symmetric positive semi-definite. PSD is tested by a Cholesky factorisation of ``(S + S^T) / 2 + delta I``
    with ``delta = m * eps * mean(|diag S|)`` (``eps`` of the dtype, ``m`` the latent size): round-off of a PSD
    matrix passes, an eigenvalue below about ``-delta`` fails. Symmetry: ``max|S - S^T| <= sqrt(eps) max|S|``.
    """
    kind = type(model).__name__
    state = dict(model._buffers)
    dtype = state["prior_mean"].dtype if torch.is_tensor(state.get("prior_mean")) else None
    for field, value in state.items():
        if not value.is_floating_point():
            raise ValueError(f"{where}: field {field!r} has dtype {value.dtype}, expected a floating-point tensor")
        if value.dtype != dtype:
            raise ValueError(f"{where}: field {field!r} is {value.dtype} but prior_mean is {dtype}; a {kind} "
                             "stores every tensor in one dtype")
    for field, shape in model._state_shapes().items():
        if tuple(state[field].shape) != tuple(shape):
            raise ValueError(f"{where}: field {field!r} has shape {tuple(state[field].shape)}, expected "
                             f"{tuple(shape)} for this {kind} ({model.n_joints} joints, {model.n_latent} latent)")
    for field, value in state.items():
        finite = torch.isfinite(value)
        if not bool(finite.all()):
            n_nan = int(torch.isnan(value).sum())
            n_bad = int((~finite).sum())
            raise ValueError(f"{where}: field {field!r} holds {n_bad} non-finite value(s) of {value.numel()} "
                             f"({n_nan} NaN, {n_bad - n_nan} inf); expected finite numbers")
    for field in ("duration", "noise_scale"):
        if not float(state[field]) > 0:
            raise ValueError(f"{where}: field {field!r} is {float(state[field])!r}; expected a positive number")
    noise = state["noise_covariance"]
    if not bool((noise > 0).all()):
        raise ValueError(f"{where}: field 'noise_covariance' holds {int((noise <= 0).sum())} variance(s) <= 0 of "
                         f"{noise.numel()} ({noise.tolist()}); expected positive observation-noise variances")
    cov = state["prior_covariance"]
    m = cov.shape[-1]
    if m:
        eps = torch.finfo(cov.dtype).eps
        scale = float(cov.abs().max())
        asymmetry = float((cov - cov.mT).abs().max())
        if asymmetry > eps**0.5 * scale:
            raise ValueError(f"{where}: field 'prior_covariance' is not symmetric (max |S - S^T| = {asymmetry:.3g}, "
                             f"max |S| = {scale:.3g}); expected a covariance matrix")
        delta = m * eps * float(cov.diagonal().abs().mean())
        jittered = 0.5 * (cov + cov.mT) + delta * torch.eye(m, dtype=cov.dtype)
        _, info = torch.linalg.cholesky_ex(jittered)
        if int(info) != 0:
            smallest = float(torch.linalg.eigvalsh(0.5 * (cov + cov.mT))[0])
            raise ValueError(f"{where}: field 'prior_covariance' is not positive semi-definite (smallest eigenvalue "
                             f"{smallest:.3g}, Cholesky tolerance {delta:.3g}); expected a covariance matrix")
