"""Checks of training input shared by the models: one place for the error messages users see."""

from __future__ import annotations

from typing import Sequence

import torch

__all__ = ["validate_training_data"]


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
