"""NLAAF: nonlinear alignment and averaging filter (Gupta et al. 1996), tournament style, with LTW alignment.

Every demonstration starts as its own template (linearly resampled to the phase grid, weight 1). In
each round the templates are paired up in order, the second of each pair is warped onto the first with
:func:`~torchmotion.align.ltw.local_time_warp` (all pairs of a round in one batched fit), and the pair is
replaced by its weighted average, taken both in value and in time: the average of the point
``a(s)`` and the point ``b(w(s))`` sits at time ``(n_a s + n_b w(s)) / (n_a + n_b)``, so the template
keeps the mean timing instead of the first member's. The average is resampled onto the grid; an odd
template waits for the next round. It ends when one template is left (``ceil(log2 n)`` rounds).
"""

from __future__ import annotations

import torch

from .ltw import local_time_warp, pad_demos
from .warp import invert_monotone, phase_grid, resample_along

__all__ = ["nlaaf", "resample_linear"]


def resample_linear(demos, n_samples: int) -> torch.Tensor:
    """Each ``(T_i, D)`` demonstration linearly resampled to ``n_samples`` (``(n, N, D)``)."""
    values, lengths = pad_demos(demos)
    grid = phase_grid(n_samples, values.dtype).expand(values.shape[0], -1)
    return resample_along(values, lengths, grid)


def nlaaf(demos, n_samples: int = 100, **ltw_options) -> torch.Tensor:
    """Tournament NLAAF template of a set of demonstrations.

    Args:
        demos: list of ``(T_i, D)`` tensors (or Demonstrations).
        n_samples: ``N``, samples of the phase grid.
        ltw_options: passed to :func:`~torchmotion.align.ltw.local_time_warp`.

    Returns:
        ``(N, D)`` template (computed in float64, returned in the demonstrations' dtype).
    """
    return nlaaf_float64(demos, n_samples, **ltw_options).to(pad_demos(demos)[0].dtype)


def nlaaf_float64(demos, n_samples: int = 100, **ltw_options) -> torch.Tensor:
    """:func:`nlaaf` before the cast to the demonstrations' dtype (``align_demos`` warps onto this float64 template:
    a template rounded to float32 moves LTW's result by more than float32 rounding, see ``local_time_warp``)."""
    values, lengths = pad_demos(demos)  # float64 throughout, as local_time_warp computes
    items = list(resample_along(values.double(), lengths, phase_grid(n_samples).expand(values.shape[0], -1)))
    weights = [1.0] * len(items)
    grid = phase_grid(n_samples, items[0].dtype)
    while len(items) > 1:
        pairs = len(items) // 2
        a = torch.stack(items[0 : 2 * pairs : 2])
        b = torch.stack(items[1 : 2 * pairs : 2])
        wa = torch.tensor(weights[0 : 2 * pairs : 2], dtype=a.dtype).view(-1, 1)
        wb = torch.tensor(weights[1 : 2 * pairs : 2], dtype=a.dtype).view(-1, 1)
        fit = local_time_warp(b, a, **ltw_options)
        t = (wa * grid + wb * fit.warps) / (wa + wb)  # (pairs, N) strictly increasing, 0 to 1
        mean = (wa.unsqueeze(-1) * a + wb.unsqueeze(-1) * fit.values) / (wa + wb).unsqueeze(-1)
        at = invert_monotone(t, grid)  # phases of the pair's time axis that land on the grid
        lengths = torch.full((pairs,), n_samples, dtype=torch.long)
        merged = resample_along(mean, lengths, at)
        new_items = list(merged)
        new_weights = (wa + wb).flatten().tolist()
        if len(items) % 2:
            new_items.append(items[-1])
            new_weights.append(weights[-1])
        items, weights = new_items, new_weights
    return items[0]
