"""``align_demos``: put a set of demonstrations on a common phase axis (paper III-A-1, second step)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .dba import dba
from .ltw import local_time_warp, pad_demos
from .nlaaf import nlaaf_float64, resample_linear
from .warp import phase_grid

__all__ = ["AlignedDemos", "align_demos", "METHODS"]


@dataclass
class AlignedDemos:
    """Demonstrations on a common phase grid.

    Attributes:
        values: ``(n, N, D)`` demo ``i`` at phase ``s_k = k/(N-1)``.
        durations: ``(n,)`` raw durations ``(T_i - 1) / rate`` in seconds.
        warps: ``(n, N)`` normalised time of demo ``i`` (0 = first, 1 = last sample) at each phase.
        template: ``(N, D)`` the template the demos were warped onto (the linear mean for "linear").
        method: the method used.
    """

    values: torch.Tensor
    durations: torch.Tensor
    warps: torch.Tensor
    template: torch.Tensor
    method: str


def _linear(demos, n_samples, **_):
    values = resample_linear(demos, n_samples)
    warps = phase_grid(n_samples, values.dtype).expand(values.shape[0], -1).clone()
    return values, warps, values.mean(0)


def _ltw_nlaaf(demos, n_samples, **ltw_options):
    template = nlaaf_float64(demos, n_samples, **ltw_options)
    fit = local_time_warp(demos, template, **ltw_options)
    return fit.values, fit.warps, template.to(fit.values.dtype)


def _dba(demos, n_samples, n_iter: int = 5, **ltw_options):
    template = dba(demos, n_samples, n_iter=n_iter)
    fit = local_time_warp(demos, template, **ltw_options)
    return fit.values, fit.warps, template


#: name -> function(demos, n_samples, **options) -> (values (n, N, D), warps (n, N), template (N, D))
METHODS = {"ltw_nlaaf": _ltw_nlaaf, "dba": _dba, "linear": _linear}


def align_demos(demos, rate: float, method: str = "ltw_nlaaf", n_samples: int = 100, **options) -> AlignedDemos:
    """Align demonstrations of one motion onto a common phase axis.

    Args:
        demos: list of ``(T_i, D)`` tensors (or :class:`~torchmotion.data.Demonstration`).
        rate: sampling rate in Hz (for the durations).
        method: ``"ltw_nlaaf"`` (NLAAF template, then LTW of every demo onto it; the paper's),
            ``"dba"`` (DBA template, then LTW) or ``"linear"`` (plain resampling).
        n_samples: ``N``, samples of the phase grid (0 to 1 inclusive).
        options: passed on (``n_bases``, ``n_steps``, ``lr``, ``smoothness`` of LTW; ``n_iter`` of DBA).

    Returns:
        :class:`AlignedDemos`.

    Raises:
        ValueError: no demos, fewer than 2 samples, different joint counts, NaN/inf, a constant demo
            (for the warping methods), unknown method, non-positive rate.

    Shape:
        demos ``n x (T_i, D)`` -> values ``(n, N, D)``, durations ``(n,)``, warps ``(n, N)``.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {sorted(METHODS)}; got {method!r}")
    if not rate > 0:
        raise ValueError(f"rate must be positive (Hz); got {rate}")
    values, lengths = pad_demos(demos)  # validates shapes, lengths, finiteness
    phase_grid(n_samples)  # validates n_samples
    demos = [values[i, : lengths[i]] for i in range(values.shape[0])]
    if method != "linear":
        for k, x in enumerate(demos):
            if bool((x.amax(0) - x.amin(0) <= 1e-9 * (1 + x.abs().amax())).all()):
                raise ValueError(f"demonstration {k} is constant over time: there is no timing to align")
    out, warps, template = METHODS[method](demos, n_samples, **options)
    durations = (lengths - 1).to(values.dtype) / rate
    return AlignedDemos(values=out, durations=durations, warps=warps, template=template, method=method)
