"""Local time warping: a smooth monotone warp of each demonstration onto a reference, by gradient descent.

For demonstration ``y_i`` (``T_i`` samples, normalised time ``u in [0, 1]``) and a reference ``r`` on the
phase grid ``s_k`` (``N`` samples), find basis weights ``theta_i`` of the warp ``w_i`` (see
:mod:`torchmotion.align.warp`) minimising

.. math:: \\frac{1}{N D} \\sum_{k, d} \\Big(\\frac{y_{i,d}(w_i(s_k)) - r_{k,d}}{\\sigma_d}\\Big)^2
          + \\lambda \\frac{1}{K} \\|\\theta_i\\|^2

(``sigma_d`` the reference's spread per joint, so the joints weigh alike). All demonstrations are fitted
at once (the losses are independent, their sum is minimised with Adam). Gradient descent on a warp has
local minima, so it starts from the warp that a ``symmetric2`` DTW path suggests (the mean demo time
matched to each reference sample), first fitted in the least-squares sense, then refined on the signal.
A continuous, strictly monotone warp avoids the repeated samples and jumps of a raw DTW path
(paper III-A-1, after Maeda's LTW note).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchmotion.functional.dtw import dtw, warping_path

from .warp import resample_along, warp_bases, warp_from_params

__all__ = ["LTWResult", "local_time_warp", "pad_demos", "dtw_warp"]


@dataclass
class LTWResult:
    """Output of :func:`local_time_warp`.

    Attributes:
        warps: ``(n, N)`` normalised demo time at each reference phase (strictly increasing, 0 to 1).
        values: ``(n, N, D)`` each demonstration resampled along its warp.
        loss: ``(n,)`` final mean squared (normalised) misfit per demonstration.
        params: ``(n, K)`` basis weights of the warps.
    """

    warps: torch.Tensor
    values: torch.Tensor
    loss: torch.Tensor
    params: torch.Tensor


def pad_demos(demos) -> tuple[torch.Tensor, torch.Tensor]:
    """Stack ``T_i x D`` demonstrations into ``(n, T_max, D)`` (edge-padded) and their ``lengths (n,)``."""
    if isinstance(demos, torch.Tensor):
        if demos.ndim != 3:
            raise ValueError(f"demos as a tensor must be (n, T, D); got {tuple(demos.shape)}")
        demos = list(demos)
    if len(demos) == 0:
        raise ValueError("no demonstrations given")
    demos = [x if isinstance(x, torch.Tensor) else getattr(x, "values", x) for x in demos]
    D = demos[0].shape[-1] if demos[0].ndim == 2 else None
    for k, x in enumerate(demos):
        if not isinstance(x, torch.Tensor) or x.ndim != 2:
            raise ValueError(f"demonstration {k} must be a (T, D) tensor; got {getattr(x, 'shape', type(x))}")
        if x.shape[-1] != D:
            raise ValueError(f"demonstration {k} has {x.shape[-1]} joints, demonstration 0 has {D}")
        if x.shape[0] < 2:
            raise ValueError(f"demonstration {k} has {x.shape[0]} sample(s); at least 2 are needed")
        if not x.is_floating_point() or not bool(torch.isfinite(x).all()):
            raise ValueError(f"demonstration {k} must be floating point without NaN/inf")
    dtype = torch.promote_types(demos[0].dtype, torch.float32)
    lengths = torch.tensor([x.shape[0] for x in demos], dtype=torch.long)
    T = int(lengths.max())
    out = torch.stack([torch.cat([x, x[-1:].expand(T - x.shape[0], -1)]).to(dtype) for x in demos])
    return out, lengths


def dtw_warp(reference: torch.Tensor, demo: torch.Tensor) -> torch.Tensor:
    """Monotone warp suggested by a symmetric2 DTW path: mean normalised demo time per reference sample.

    Shape:
        reference ``(N, D)``, demo ``(T, D)`` -> ``(N,)``.
    """
    res = dtw(reference, demo, "symmetric2")
    path = warping_path(reference, demo, res)
    N, T = reference.shape[0], demo.shape[0]
    total = torch.zeros(N, dtype=torch.float64).index_add_(0, path[:, 0], path[:, 1].double())
    count = torch.zeros(N, dtype=torch.float64).index_add_(0, path[:, 0], torch.ones(len(path), dtype=torch.float64))
    return (total / count / (T - 1)).to(reference.dtype)


def local_time_warp(
    demos,
    reference: torch.Tensor,
    n_bases: int = 12,
    n_steps: int = 150,
    lr: float = 0.1,
    smoothness: float = 1e-3,
    init: str = "dtw",
) -> LTWResult:
    """Warp every demonstration onto ``reference`` (see the module docstring).

    Args:
        demos: list of ``(T_i, D)`` tensors (or Demonstrations), or an ``(n, T, D)`` tensor.
        reference: ``(N, D)`` shared reference, or ``(n, N, D)`` one per demonstration.
        n_bases: Gaussian bases of the log-slope of each warp.
        n_steps: Adam steps on the signal misfit.
        lr: Adam step size.
        smoothness: weight ``lambda`` of the penalty on the basis weights.
        init: ``"dtw"`` (start from a DTW path) or ``"linear"`` (identity warp).

    Returns:
        :class:`LTWResult`.

    Shape:
        demos ``n x (T_i, D)``, reference ``(N, D)`` or ``(n, N, D)`` -> warps ``(n, N)``,
        values ``(n, N, D)``.
    """
    values, lengths = pad_demos(demos)
    n, D = values.shape[0], values.shape[-1]
    if reference.ndim == 2:
        reference = reference.unsqueeze(0).expand(n, -1, -1)
    if reference.ndim != 3 or reference.shape[0] != n or reference.shape[-1] != D:
        raise ValueError(f"reference must be (N, {D}) or ({n}, N, {D}); got {tuple(reference.shape)}")
    reference = reference.detach().to(values.dtype)
    N = reference.shape[1]
    if init not in ("dtw", "linear"):
        raise ValueError(f"init must be 'dtw' or 'linear'; got {init!r}")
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


def _fit(theta: torch.Tensor, loss_fn, n_steps: int, lr: float) -> torch.Tensor:
    theta = theta.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([theta], lr=lr)
    for _ in range(n_steps):
        opt.zero_grad()
        loss_fn(theta).sum().backward()
        opt.step()
    return theta.detach()

