"""Reference predictors run on the same folds as the framework, so each of its numbers has a yardstick.

* :func:`nearest_neighbour_intent`: the observed prefix against every training demonstration with open-end
  DTW (the prefix must match the beginning of a demonstration, any length of it); the label of the nearest wins.
* :func:`hold_last`: the future equals the last observation.
* :func:`model_mean_prediction`: the unconditioned model's mean at the estimated future phases.
* :func:`conditioned_prediction`: the framework's prediction, re-derived from what it saw: the model
  conditioned on the observation at each crossing of a multiple of 5 % progress, then eq. 4 at the future
  phases. With the true phases (and the true model) it is the oracle that separates phase errors from model
  errors.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch

__all__ = [
    "open_end_dtw_cost",
    "nearest_neighbour_intent",
    "hold_last",
    "future_phases",
    "model_mean_prediction",
    "predictive_mean_std",
    "conditioning_indices",
    "conditioned_prediction",
]


def open_end_dtw_cost(query: torch.Tensor, references: Sequence[torch.Tensor]) -> torch.Tensor:
    """Open-end DTW cost of one query against each of several references of different lengths.

    Asymmetric step pattern (every query sample is matched exactly once, to a reference sample at most two steps
    on), so costs of different references are sums over the same number of query samples and compare fairly;
    the start is fixed (both begin at their first sample), the end is free along the reference.

    Args:
        query: the observed prefix.
        references: the training demonstrations.

    Returns:
        The cost (sum of squared Euclidean distances along the best path) per reference.

    Shape:
        query (Tq, D), references R x (Tr_i, D) -> (R,).
    """
    if query.dim() != 2 or not references:
        raise ValueError(f"query must be (T, D) and references non-empty; got {tuple(query.shape)}, {len(references)}")
    dtype = torch.float64
    lengths = torch.tensor([r.shape[0] for r in references])
    ref = torch.full((len(references), int(lengths.max()), query.shape[-1]), math.nan, dtype=dtype)
    for k, r in enumerate(references):
        ref[k, : r.shape[0]] = r.to(dtype)
    q = query.to(dtype)
    local = (q[None, :, None, :] - ref[:, None, :, :]).pow(2).sum(-1)  # (R, Tq, Tr)
    local = torch.nan_to_num(local, nan=math.inf)
    inf = torch.full((len(references), 2), math.inf, dtype=dtype)
    acc = torch.full_like(local[:, 0], math.inf)
    acc[:, 0] = local[:, 0, 0]
    for i in range(1, q.shape[0]):
        padded = torch.cat([inf, acc], dim=1)  # D(i-1, j), D(i-1, j-1), D(i-1, j-2)
        best = torch.minimum(torch.minimum(padded[:, 2:], padded[:, 1:-1]), padded[:, :-2])
        acc = local[:, i] + best
    return acc.min(dim=1).values


def nearest_neighbour_intent(
    prefix: torch.Tensor, demos: Sequence[torch.Tensor], labels: Sequence[str], downsample: int = 1
) -> str:
    """Label of the training demonstration nearest to the observed prefix under open-end DTW.

    Shape:
        prefix (T, D), demos n x (T_i, D) -> one label.
    """
    if len(demos) != len(labels):
        raise ValueError(f"{len(demos)} demonstrations but {len(labels)} labels")
    step = max(1, int(downsample))
    cost = open_end_dtw_cost(prefix[::step], [d[::step] for d in demos])
    return labels[int(torch.argmin(cost))]


def hold_last(last: torch.Tensor, length: int) -> torch.Tensor:
    """The last observation held for ``length`` future samples. Shape: last (D,) -> (length, D)."""
    return last.reshape(1, -1).expand(int(length), -1).clone()


def future_phases(onset: int, current: int, speed: float, duration: float, rate: float) -> torch.Tensor:
    """Phases of the samples after ``current`` until the phase passes 1, under ``s = v t / T_nom``.

    Args:
        onset: the motion's (estimated) first sample.
        current: the sample of the last conditioning; the prediction starts one sample later.
        speed: phase speed ``v``.
        duration: the model's nominal duration ``T_nom`` in seconds.
        rate: sampling rate in Hz.

    Shape:
        -> (L,) with L = the number of future samples whose phase is at most 1.
    """
    if speed <= 0 or not math.isfinite(speed):
        return torch.zeros(0, dtype=torch.float64)
    last = onset + duration * rate / speed  # sample index at which s = 1
    stop = max(int(current) + 1, int(math.floor(last + 1e-9)) + 1)  # empty when the phase is already past 1
    k = torch.arange(int(current) + 1, stop, dtype=torch.float64)
    return speed * (k - onset) / rate / duration


def predictive_mean_std(model, phases: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. 4 mean and marginal std of ``model`` at ``phases`` (empty ``(0, D)`` when there are none).

    Shape:
        phases (L,) -> (L, D), (L, D).
    """
    dtype = model.prior_mean.dtype
    if phases.numel() == 0:
        empty = torch.zeros(0, len(model.joint_names), dtype=dtype)
        return empty, empty.clone()
    with torch.no_grad():
        mean, var = model.predict_mean_var(phases.to(dtype).clamp(0.0, 1.0))
    return mean, var.clamp_min(0).sqrt()


def model_mean_prediction(model, phases: torch.Tensor) -> torch.Tensor:
    """Unconditioned mean of ``model`` at ``phases``. Shape: phases (L,) -> (L, D)."""
    with torch.no_grad():
        return model.mean(phases.to(model.prior_mean.dtype))


def conditioning_indices(phases: torch.Tensor, level: float, every: float = 0.05) -> list[int]:
    """Indices (into ``phases``) of the first sample at or past each multiple of ``every``, up to ``level``.

    The study conditions "every 5 % progress"; a multiple skipped by a jump of the phase is taken at the sample
    that passed it, and one sample that passes several multiples is used once.

    Shape:
        phases (T,) -> list of indices, increasing.
    """
    out: list[int] = []
    n_steps = int(math.floor(level / every + 1e-9))
    p = torch.nan_to_num(phases.to(torch.float64), nan=-1.0)
    for k in range(1, n_steps + 1):
        hit = torch.nonzero(p >= k * every - 1e-9).reshape(-1)
        if hit.numel() and (not out or int(hit[0]) > out[-1]):
            out.append(int(hit[0]))
    return out


def conditioned_prediction(
    model,
    observed_phases: torch.Tensor,
    observed: torch.Tensor,
    level: float,
    phases_future: torch.Tensor,
    process_noise: float = 0.001,
    every: float = 0.05,
):
    """Condition ``model`` on the observations at each 5 % crossing up to ``level``; predict at future phases.

    Args:
        model: a :class:`torchmotion.models.TrajectoryModel`.
        observed_phases: phase of each observed sample since the onset (estimated, or true for the oracle).
        observed: the observed samples.
        level: progress at which the prediction is made.
        phases_future: phases at which to predict.
        process_noise: ``rho_cond**2`` of the constant process model between updates.

    Returns:
        ``(mean (L, D), std (L, D), nis (C,) or None)``; nothing is conditioned when no crossing was seen.

    Shape:
        observed_phases (T,), observed (T, D), phases_future (L,).
    """
    dtype = model.prior_mean.dtype
    idx = conditioning_indices(observed_phases, level, every)
    nis = None
    with torch.no_grad():
        # one Kalman update per crossing, each after the constant-process-model prediction (eqs. 8-10), as
        # the framework runs it online; the NIS of each update has D degrees of freedom
        values = []
        for i in idx:
            s_obs = observed_phases[i : i + 1].to(dtype).clamp(0.0, 1.0)
            model, n = model.condition(s_obs, observed[i : i + 1].to(dtype), process_noise=process_noise)
            values.append(torch.as_tensor(n).reshape(()))
        nis = torch.stack(values) if values else None
    mean, std = predictive_mean_std(model, phases_future)
    return mean, std, nis
