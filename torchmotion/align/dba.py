"""DBA: DTW barycenter averaging (Petitjean, Ketterlin & Gancarski 2011), the modern alternative to NLAAF.

Start from the mean of the linearly resampled demonstrations; repeat: align every demonstration to the
current template with ``symmetric2`` DTW and replace each template sample by the mean of all
demonstration samples its paths matched to it. Each iteration cannot increase the total DTW cost
(within one iteration the assignment step and the averaging step both lower it).
"""

from __future__ import annotations

import torch

from torchmotion.functional.dtw import dtw, warping_path

from .ltw import pad_demos
from .nlaaf import resample_linear

__all__ = ["dba"]


def dba(demos, n_samples: int = 100, n_iter: int = 5, return_costs: bool = False):
    """DBA template of a set of demonstrations.

    Args:
        demos: list of ``(T_i, D)`` tensors (or Demonstrations).
        n_samples: ``N``, samples of the template.
        n_iter: refinement iterations.
        return_costs: also return the total DTW cost before each iteration and after the last.

    Returns:
        ``(N, D)`` template (and a list of ``n_iter + 1`` costs if asked).
    """
    values, lengths = pad_demos(demos)
    template = resample_linear(demos, n_samples).mean(0)
    costs = []
    for it in range(n_iter + 1):
        total = torch.zeros_like(template)
        count = torch.zeros(n_samples, dtype=template.dtype)
        cost = 0.0
        for i in range(values.shape[0]):
            demo = values[i, : lengths[i]]
            res = dtw(template, demo, "symmetric2")
            cost += float(res.cost)
            if it == n_iter:
                continue
            path = warping_path(template, demo, res)
            total.index_add_(0, path[:, 0], demo[path[:, 1]])
            count.index_add_(0, path[:, 0], torch.ones(len(path), dtype=template.dtype))
        costs.append(cost)
        if it < n_iter:
            template = total / count.unsqueeze(-1)
    return (template, costs) if return_costs else template
