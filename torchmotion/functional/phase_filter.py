"""Iterated EKF on the scalar phase speed of every motion model at once (paper III-C).

The state of one filter is the phase speed ``v`` of one model; the phase of the ongoing motion is
``s_n = v t_n / T_nom`` with ``t_n`` the time since the onset. The measurement function is the model's
mean trajectory, ``h(v) = m(v t_n / T_nom)`` with ``m(s) = H(s) mu_x + b(s)``, so its Jacobian is
``J = (t_n / T_nom) m'(s)`` (a ``D``-vector). With ``R = r I`` the ``D``-dimensional update reduces to
scalars (information form): ``S^{-1} J = J / (r + P |J|^2)``, hence

.. math::

    K \\nu = \\frac{P^- J^T \\nu}{r + P^- |J|^2}, \\qquad
    P^+ = \\frac{r P^-}{r + P^- |J|^2} + \\frac{(v_{clip} - v_{unc})^2}{\\nu^T S^{-1} \\nu}

The constraint ``0 <= s_n <= 1`` is ``A v <= c`` with ``A = [-t_n/T, t_n/T]``; for a scalar state the
projected state is exactly the updated ``v`` clipped to ``[0, T_nom / t_n]``. The gain is the
minimum-trace Joseph-form gain subject to that constraint (the paper's argmin, Simon & Chia's gain
projection), whose Joseph-form covariance is the second term above. The iterations are unrolled Python steps without in-place updates, so
gradients reach ``Q``, ``R`` and the observations. The predictor's variant for means tabulated on a grid, which
finds the same fixed point in closed form, is :mod:`torchmotion.functional.phase_filter_table`.

References:
    Tanghe et al., "Predicting seat-off and detecting start-of-assistance events for sit-to-stand
    with an exoskeleton" (IEKF with constrained gain); Simon & Chia 2002, "Kalman filtering with state
    equality constraints".
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import torch
from torch import Tensor

__all__ = ["PhaseFilterResult", "iekf_phase_update", "DEFAULT_P0", "DEFAULT_V0"]

#: Initial variance of the phase speed in the paper, from the spread of execution times.
DEFAULT_P0 = 0.0038691
#: Initial phase speed: the motion runs at the nominal speed.
DEFAULT_V0 = 1.0

MeanFn = Callable[[Tensor], tuple[Tensor, Tensor]]


class PhaseFilterResult(NamedTuple):
    """Posterior of the phase speed after one IEKF update.

    Attributes:
        speed: updated phase speed ``v`` (*B, M).
        variance: its variance ``P`` (*B, M).
        phase: ``s = v t / T_nom`` at the update (*B, M), in ``[0, 1]`` (None when not asked for:
            ``iekf_phase_update_table(with_phase=False)``).
        iterations: number of IEKF iterations that ran (a Python int, the same for the whole batch).
    """

    speed: Tensor
    variance: Tensor
    phase: Tensor | None
    iterations: int


def _value(x: Tensor) -> Tensor:
    """``x`` without its graph (no op when it has none: the iterations are counted in ops)."""
    return x.detach() if x.requires_grad else x


def iekf_phase_update(
    speed: Tensor,
    variance: Tensor,
    elapsed: Tensor,
    observation: Tensor,
    mean_fn: MeanFn,
    duration: Tensor,
    noise_variance: Tensor,
    process_noise: Tensor | float,
    *,
    tol: float = 1e-6,
    max_iter: int = 200,
    safeguard: bool = True,
) -> PhaseFilterResult:
    """One predict + iterated, constrained update of the phase-speed filter of every model.

    Args:
        speed: prior phase speed ``v_{n-1}`` per model.
        variance: its variance ``P_{n-1}``.
        elapsed: time since the onset ``t_n`` in seconds (per stream, or per stream and model).
        observation: the current sample ``z_n``.
        mean_fn: ``s (*B, M) -> (m(s) (*B, M, D), m'(s) (*B, M, D))``, the models' mean trajectories
            and their phase derivatives.
        duration: nominal durations ``T_nom`` in seconds per model.
        noise_variance: ``r`` in ``R = r I`` per model (``sigma_avg^2`` times a scale).
        process_noise: ``Q``, scalar or per model.
        tol: stop when every ``|v_{i+1} - v_i| < tol``.
        max_iter: at most this many iterations.
        safeguard: keep a bracket of the fixed point of the Gauss-Newton map ``g`` (``f(v) = g(v) - v``
            is >= 0 at ``v = 0`` and <= 0 at ``v = T/t``) and, from the second iteration on, take the
            secant root of ``f`` through the last two iterates when it lies inside the bracket (the
            regula-falsi root on a sign flip; superlinear where the plain iteration converges linearly), else
            the Gauss-Newton iterate while it stays inside without a flip, else bisect. The plain IEKF can
            cycle for ``max_iter`` iterations on a model that fits the observation badly and then stops at
            an arbitrary point of the cycle; with the bracket it converges onto a stationary point. It
            converges to the same fixed point as the textbook iteration (``safeguard=False``) in fewer
            iterations, and its gradient at convergence is the implicit one, ``(dg/dθ) / (1 - g')``.

    Returns:
        :class:`PhaseFilterResult`.

    Shape:
        speed, variance: (*B, M); elapsed: (*B,) or (*B, M); observation: (*B, D);
        duration, noise_variance: (M,) or broadcastable to (*B, M).

    >>> import math, torch
    >>> mean_fn = lambda s: (torch.sin(math.pi * s)[..., None] * 30, (math.pi * 30 * torch.cos(math.pi * s))[..., None])
    >>> v = torch.ones(1, 1); P = torch.full((1, 1), 0.0038691)
    >>> out = iekf_phase_update(v, P, torch.tensor([0.3]), torch.tensor([[15.0]]), mean_fn,
    ...                         torch.tensor([1.0]), torch.tensor([1.0]), 1e-3)
    >>> 0.0 <= float(out.phase) <= 1.0
    True
    """
    if elapsed.dim() == speed.dim() - 1:
        elapsed = elapsed.unsqueeze(-1)
    ratio = elapsed / duration  # ds/dv = t_n / T_nom, (*B, M)
    tiny = torch.finfo(speed.dtype).tiny
    # Upper bound of v so that s <= 1; unbounded (a large finite number) before any time has elapsed.
    v_max = torch.where(ratio > 0, 1.0 / ratio.clamp_min(tiny), torch.full_like(ratio, 1e6))
    v_prior = speed
    p_prior = variance + process_noise
    obs = observation.unsqueeze(-2)  # (*B, 1, D) against (*B, M, D)
    ratio_u = ratio.unsqueeze(-1)

    first = mean_fn(v_prior * ratio)
    if safeguard and len(first) == 4:  # the mean function gives its exact slopes: Newton steps
        v_i, dv, iterations = _newton_iterations(v_prior, p_prior, ratio, v_max, obs, noise_variance, mean_fn, first,
                                                 tol, max_iter)
    else:
        v_i, dv, iterations = _gauss_newton_iterations(v_prior, p_prior, ratio, v_max, obs, noise_variance, mean_fn,
                                                       first, tol, max_iter, safeguard)
    dv = dv.unsqueeze(-1)

    # Covariance with the Jacobian at the final estimate.
    mean, dmean = mean_fn(v_i * ratio)[:2]
    jac = dmean * ratio_u
    innovation = obs - mean - jac * dv
    jj = (jac * jac).sum(-1)
    jnu = (jac * innovation).sum(-1)
    denom = noise_variance + p_prior * jj
    v_unc = v_prior + p_prior * jnu / denom
    # Projected gain (Simon & Chia): the minimum-trace gain subject to K nu = v_clip - v^- is
    # K_p = K - (K nu - delta) nu^T S^-1 / (nu^T S^-1 nu); its Joseph-form covariance is the optimal
    # one plus (v_clip - v_unc)^2 / (nu^T S^-1 nu). With S = r I + P J J^T everything stays scalar.
    nn_ = (innovation * innovation).sum(-1)
    nu_s_nu = (nn_ - p_prior * jnu**2 / denom) / noise_variance
    excess = torch.minimum(torch.maximum(v_unc, torch.zeros_like(v_unc)), v_max) - v_unc
    clipped = (excess != 0) & (nu_s_nu > tiny)
    correction = torch.where(clipped, excess**2 / torch.where(clipped, nu_s_nu, torch.ones_like(nu_s_nu)),
                             torch.zeros_like(nu_s_nu))
    p_post = p_prior * noise_variance / denom + correction
    return PhaseFilterResult(v_i, p_post, (v_i * ratio).clamp(0.0, 1.0), iterations)


def _gauss_newton_iterations(v_prior, p_prior, ratio, v_max, obs, noise_variance, mean_fn, first, tol, max_iter,
                             safeguard):
    """Gauss-Newton iterations of the IEKF (secant/bisection safeguard); ``first`` is ``mean_fn`` at ``v^-``."""
    ratio_u = ratio.unsqueeze(-1)
    v_i = v_prior
    zero = torch.zeros_like(v_prior)
    # bracket [lo, hi] of the root of f(v) = g(v) - v, stacked so that one `where` updates both ends
    sides = torch.tensor([1.0, -1.0], dtype=v_prior.dtype, device=v_prior.device).view(2, *([1] * v_prior.dim()))
    lohi = torch.stack([zero, v_max.detach().expand_as(v_prior)])
    f_last = v_last = zero
    # Each filter stops at its own convergence (frozen afterwards), so a batch gives exactly the
    # per-filter results whatever else it contains. Few ops per iteration: each small op costs ~3 us.
    done = torch.zeros(v_prior.shape, dtype=torch.bool, device=v_prior.device)
    dv = zero  # v^- - v_i
    iterations = 0
    for iterations in range(1, max_iter + 1):
        mean, dmean = first if iterations == 1 else mean_fn(v_i * ratio)[:2]
        jac = dmean * ratio_u
        # IEKF update linearised at v_i: v^- + K (z - h(v_i) - J (v^- - v_i))
        jj = torch.linalg.vecdot(jac, jac)
        jnu = torch.linalg.vecdot(jac, obs - mean) - jj * dv
        v_unc = v_prior + p_prior * jnu / (noise_variance + p_prior * jj)
        candidate = torch.clamp(v_unc, zero, v_max)  # the Gauss-Newton iterate g(v_i)
        step = candidate - v_i
        if safeguard:
            # f(v) = g(v) - v has f(0) >= 0 >= f(v_max): keep the bracket of its root up to date.
            vd, f = _value(v_i), _value(step)
            lohi = torch.where(f.sign() == sides, vd, lohi)
            lo, hi = lohi.unbind(0)
            inside = (candidate > lo) & (candidate < hi) | (f == 0)
            if iterations == 1:
                step = torch.where(inside, step, 0.5 * (lo + hi) - vd)  # Gauss-Newton, or bisect
            else:
                # Secant on f through the last two iterates (superlinear where Gauss-Newton converges
                # linearly; the regula-falsi root when it flips sign), written as the relaxed Gauss-Newton
                # step w (g(v) - v) with w = 1 / (1 - g') detached: at the fixed point the gradient is then
                # the implicit one, (dg/dtheta) / (1 - g'). Only inside the bracket (inf/NaN when f = f_last
                # fail the test).
                w_sec = (vd - v_last) / (f_last - f)
                secant = vd + w_sec * f
                use_secant = (secant > lo) & (secant < hi)
                w = torch.where(use_secant, w_sec, inside)  # weight of g(v_i) - v_i: 1 (Gauss-Newton), 0
                # bisect where neither step stays inside the bracket (cycles cannot persist)
                step = w * step + torch.where(inside | use_secant, 0.0, 0.5 * (lo + hi) - vd)
            f_last, v_last = f, vd
        step = torch.where(done, 0.0, step)
        v_i = v_i + step
        dv = v_prior - v_i
        done = done | (_value(step).abs() < tol)
        if bool(done.all()):
            break
    return v_i, dv, iterations


def _newton_iterations(v_prior, p_prior, ratio, v_max, obs, r, mean_fn, first, tol, max_iter):
    """Newton's method on the stationarity condition of the MAP objective, inside a bracket.

    The fixed points of the Gauss-Newton map ``g`` are the roots of ``F(v) = r (v^- - v) + P J(v)^T (z - m(v))``
    (``g(v) - v = F / (r + P |J|^2)``), so Newton on ``F`` converges to the same fixed point, quadratically: with
    the exact slopes ``dm/ds`` and ``dm'/ds`` of the mean function (for a piecewise-linear table, those of the
    cell), ``F' = -r + P c^2 (dm'/ds . (z - m) - m' . dm/ds)`` with ``c = t_n / T_nom``. The Newton step is written
    as the relaxed Gauss-Newton step ``w (g(v) - v)``, ``w = (r + P |J|^2) / -F'`` detached (``1 / (1 - g')``, so at
    the fixed point the gradient is the implicit one), ``w = 1`` where ``g`` is clipped (``g' = 0``). A step that
    leaves the open bracket of the root bisects it. The bracket starts at ``(0, v_max + ulp)``: the clipped fixed
    point ``v = v_max`` (phase 1, the end of a motion) is reached by its step instead of ~20 bisections, while
    ``v = 0`` stays excluded as in the Gauss-Newton iteration (bisection only: a motion has not stopped).
    """
    pc = p_prior * ratio  # P c
    pc2 = pc * ratio  # P c^2
    zero = torch.zeros_like(v_prior)
    one = torch.ones((), dtype=v_prior.dtype, device=v_prior.device)
    half = torch.full((), 0.5, dtype=v_prior.dtype, device=v_prior.device)
    v_max = _value(v_max).expand_as(v_prior)
    lo, hi = zero, torch.nextafter(v_max, v_max + 1)
    done = torch.zeros(v_prior.shape, dtype=torch.bool, device=v_prior.device)
    v_i, dv, out = v_prior, zero, first
    iterations = 0
    for iterations in range(1, max_iter + 1):
        mean, dmean, slope, dslope = out
        e = obs - mean
        pjj = pc2 * (dmean * dmean).sum(-1)
        denom = r + pjj
        v_unc = v_i + (r * dv + pc * (dmean * e).sum(-1)) / denom
        candidate = torch.clamp(v_unc, zero, v_max)  # the Gauss-Newton iterate g(v_i)
        step = candidate - v_i
        vd, f = _value(v_i), _value(step)
        lo = torch.where(f > 0, vd, lo)
        hi = torch.where(f < 0, vd, hi)
        curvature = (dslope * e).sum(-1) - (dmean * slope).sum(-1)
        w = torch.where(candidate == v_unc, _value(denom / (r - pc2 * curvature)), one)
        proposal = vd + w * f
        # inside the bracket (inf/NaN weights fail the test), or a step below the resolution of v (then vd is
        # an end of the bracket)
        ok = (proposal > lo) & (proposal < hi) | (proposal == vd)
        step = torch.where(ok, w * step, half * (lo + hi) - vd)
        step = torch.where(done, zero, step)
        v_i = v_i + step
        dv = v_prior - v_i
        done = done | (_value(step).abs() < tol)
        if bool(done.all()):
            break
        out = mean_fn(v_i * ratio)
    # a bisection of the widened bracket may land within one ulp outside [0, v_max]
    v_i = torch.minimum(torch.maximum(v_i, zero), v_max)
    return v_i, v_prior - v_i, iterations
