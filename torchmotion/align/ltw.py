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

Everything runs batched over the demonstrations: the DTW grids in one call of the batched solver, their
backtracks one step of every path at a time (:func:`dtw_warps`), and the Adam steps with the misfit's
gradient written out (:func:`_adam_fit`: the same loss and the same update as ``torch.optim.Adam`` on the
autograd gradient, a third of the dispatched ops).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchmotion.functional.dtw import dtw, warping_path

from .warp import _BETA, resample_along, warp_bases, warp_from_params

__all__ = ["LTWResult", "local_time_warp", "pad_demos", "dtw_warp", "dtw_warps"]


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

    Computed in float64 and returned in the demonstrations' dtype.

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
    dtype = values.dtype
    # float64 whatever the input: Adam divides each gradient by its own running size, so float32 rounding of
    # near-zero gradient components moves the weights by up to lr per step (the former float32 path's warps
    # differed from its own float64 result by 0.03 of a demonstration on paper_like squats)
    values = values.detach().double()
    reference = reference.detach().double()
    N = reference.shape[1]
    if init not in ("dtw", "linear"):
        raise ValueError(f"init must be 'dtw' or 'linear'; got {init!r}")
    scale = reference.reshape(-1, D).std(0).clamp_min(1e-6)
    theta = torch.zeros(n, n_bases, dtype=torch.float64)
    phi = warp_bases(N, n_bases, torch.float64)
    with torch.no_grad():
        if init == "dtw":
            target = dtw_warps(reference, values, lengths)
            theta = _adam_fit(theta, phi, 100, lr, target=target)
        theta = _adam_fit(theta, phi, n_steps, lr, values=values, lengths=lengths, reference=reference, scale=scale,
                          smoothness=smoothness)
        warps = warp_from_params(theta, N, phi)
        out = resample_along(values, lengths, warps)
        loss = (((out - reference) / scale) ** 2).mean((-1, -2))
    return LTWResult(warps=warps.to(dtype), values=out.to(dtype), loss=loss.to(dtype), params=theta.to(dtype))


def dtw_warps(reference: torch.Tensor, values: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """:func:`dtw_warp` of every demonstration at once (one batched DTW, all backtracks stepped together).

    The accumulated cost of a cell depends only on cells above and to its left, so the grid of an edge-padded
    demonstration holds its own grid in its first ``lengths[b]`` columns; each path is backtracked from
    ``(N - 1, lengths[b] - 1)`` with :func:`~torchmotion.functional.dtw.warping_path`'s rule (float64
    comparisons, first of diagonal, up, left on a tie). Equal to :func:`dtw_warp` up to the rounding of the
    batched solver (a near-tie may then take the other step).

    Shape:
        reference ``(n, N, D)``, values ``(n, T_max, D)`` edge-padded, lengths ``(n,)`` -> ``(n, N)``.
    """
    n, N, D = reference.shape
    T = values.shape[1]
    acc = dtw(reference, values, "symmetric2").accumulated.double()  # (n, N, T), a view of the solver's (N, T, n)
    # +inf border, batch innermost: padded[i + 1, j + 1, b] = acc[b, i, j]; predecessors need no bounds check
    padded = torch.nn.functional.pad(acc.permute(1, 2, 0), (0, 0, 1, 0, 1, 0), value=float("inf")).reshape(-1)
    row = (T + 1) * n
    batch = torch.arange(n)
    # state per path: (flat index into padded, into the reference rows, into the demonstration rows); a step
    # back adds one row of moves (diagonal, up, left: warping_path's order of preference)
    moves = torch.tensor([[-row - n, -1, -1], [-row, -1, 0], [-n, 0, -1]])
    weight = torch.tensor([2.0, 1.0, 1.0], dtype=torch.float64)
    state = torch.stack([N * row + lengths * n + batch, batch * N + N - 1, batch * T + lengths - 1], -1)
    origin = row + n + batch  # cell (0, 0), where every path starts: it stays there
    flat_ref, flat_values = reference.reshape(n * N, D), values.reshape(n * T, D)
    visited = [state[:, 1:]]
    for step in range(N + T - 2):  # the longest path has N + T - 1 cells
        cell, ref_row, demo_row = state.unbind(-1)
        # local cost of the current cells as warping_path computes it (in the input dtype, then float64)
        here = ((flat_ref[ref_row] - flat_values[demo_row]) ** 2).sum(-1).double()
        choice = torch.addcmul(padded[cell.unsqueeze(-1) + moves[:, 0]], here.unsqueeze(-1),
                               weight).argmin(-1)  # the first minimum, as warping_path's strict comparisons
        state = torch.addcmul(state, moves[choice], (cell != origin).unsqueeze(-1).long())
        visited.append(state[:, 1:])
        if step % 32 == 31 and not bool((state[:, 0] != origin).any()):
            break
    path = torch.stack(visited, 1)  # (n, steps, 2)
    path_i, path_j = path[..., 0] - (batch * N).unsqueeze(-1), path[..., 1] - (batch * T).unsqueeze(-1)
    # a path that reached (0, 0) repeats it; count each cell once (a real step always moves)
    new = torch.ones_like(path_i, dtype=torch.bool)
    new[:, 1:] = (path_i[:, 1:] != path_i[:, :-1]) | (path_j[:, 1:] != path_j[:, :-1])
    where = (batch.unsqueeze(-1) * N + path_i)[new]
    total = torch.zeros(n * N, dtype=torch.float64).index_add_(0, where, path_j[new].double())
    count = torch.zeros(n * N, dtype=torch.float64).index_add_(0, where, torch.ones(where.shape, dtype=torch.float64))
    return (total / count).reshape(n, N).div((lengths - 1).double().unsqueeze(-1)).to(reference.dtype)


def _adam_fit(theta, phi, n_steps, lr, target=None, values=None, lengths=None, reference=None, scale=None,
              smoothness=0.0, betas=(0.9, 0.999), eps=1e-8):
    """Adam on the summed per-demonstration loss, its gradient in closed form (no autograd graph).

    With ``target``: ``100 mean_k (w_k - target_k)^2`` (the least-squares fit of the DTW warp); else the signal
    misfit of the module docstring. The gradient runs back through ``w = [0, cumsum(delta)] / sum(delta)``,
    ``delta = softplus(theta Phi^T + beta)`` and the linear interpolation, with torch's conventions where they
    matter (``softplus`` is linear above 20; the interpolation's bracket is a constant; ``w`` lies in
    ``[0, 1]`` by construction, so the clamp passes every gradient). ``w_0 = 0`` whatever ``theta``: its term
    has no gradient and is left out. The update is ``torch.optim.Adam``'s (default options), op for op.

    Shape:
        theta ``(n, K)``, phi ``(N - 1, K)``, target ``(n, N)``, values ``(n, T_max, D)``, reference
        ``(n, N, D)``, scale ``(D,)`` -> ``(n, K)``.
    """
    theta = theta.clone()
    n, K = theta.shape
    N = phi.shape[0] + 1
    beta1, beta2 = betas
    exp_avg, exp_avg_sq = torch.zeros_like(theta), torch.zeros_like(theta)
    phi_t = phi.mT.contiguous()
    offset = torch.full((N - 1,), _BETA, dtype=theta.dtype)
    if target is None:
        D = values.shape[-1]
        # joints in the middle: the sums over D below then vectorise along the phase samples
        values_t = values.transpose(1, 2).contiguous()  # (n, D, T)
        reference_t = reference[:, 1:].transpose(1, 2).contiguous()  # (n, D, N - 1)
        last = (lengths - 1).to(theta.dtype).unsqueeze(-1)  # (n, 1)
        top = last - 1
        weight = (2.0 / (scale * scale * (N * D))).view(1, D, 1)  # d/d out of mean_{k,d} ((out - ref) / scale)^2
        decay = 2.0 * smoothness / K
    else:
        target = target[:, 1:]
    for step in range(1, n_steps + 1):
        a = torch.addmm(offset, theta, phi_t)  # (n, N-1)
        cum = torch.cumsum(torch.nn.functional.softplus(a), -1)
        total = cum[:, -1:]
        w = cum / total  # w_1 .. w_{N-1}
        if target is not None:
            grad_w = (w - target).mul_(200.0 / N)
        else:
            x = w * last
            bracket = torch.minimum(x.floor(), top)
            frac = (x - bracket).unsqueeze(1)
            idx = bracket.long().unsqueeze(1).expand(-1, D, -1)
            lo = torch.gather(values_t, 2, idx)
            slope = torch.gather(values_t, 2, idx + 1).sub_(lo)
            resid = torch.addcmul(lo.sub_(reference_t), frac, slope)
            grad_w = (resid.mul_(slope).mul_(weight)).sum(1).mul_(last)
        # w_k = cum_{k-1} / total: d/d cum_j = g_{j+1} / total, and total = cum_{N-2} adds -sum_k g_k w_k / total
        grad_cum = grad_w / total
        grad_cum[:, -1] -= (grad_w * w).sum(-1) / total.squeeze(-1)
        grad_inc = grad_cum.flip(-1).cumsum(-1).flip(-1)
        grad_a = torch.ops.aten.softplus_backward(grad_inc, a, 1.0, 20.0)
        grad = grad_a @ phi if target is not None or not smoothness else torch.addmm(theta, grad_a, phi, beta=decay)
        exp_avg.lerp_(grad, 1 - beta1)
        exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        step_size = lr / (1 - beta1**step)
        denom = (exp_avg_sq.sqrt() / (1 - beta2**step) ** 0.5).add_(eps)
        theta.addcdiv_(exp_avg, denom, value=-step_size)
    return theta
