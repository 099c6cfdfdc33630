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
gradients reach ``Q``, ``R`` and the observations.

References:
    Tanghe et al., "Predicting seat-off and detecting start-of-assistance events for sit-to-stand
    with an exoskeleton" (IEKF with constrained gain); Simon & Chia 2002, "Kalman filtering with state
    equality constraints".
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import torch
from torch import Tensor

__all__ = ["PhaseFilterResult", "iekf_phase_update", "iekf_phase_update_table", "scan_table", "DEFAULT_P0",
           "DEFAULT_V0"]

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
        phase: ``s = v t / T_nom`` at the update (*B, M), in ``[0, 1]``.
        iterations: number of IEKF iterations that ran (a Python int, the same for the whole batch).
    """

    speed: Tensor
    variance: Tensor
    phase: Tensor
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


def iekf_phase_update_table(
    speed: Tensor,
    variance: Tensor,
    elapsed: Tensor,
    observation: Tensor,
    table: Tensor,
    grid_offset: Tensor,
    duration: Tensor,
    noise_variance: Tensor,
    process_noise: Tensor | float,
    *,
    window: int = 8,
    max_iter: int = 200,
    scan: Tensor | None = None,
) -> PhaseFilterResult:
    """:func:`iekf_phase_update` for mean trajectories given as piecewise-linear tables: the fixed point exactly.

    With ``m`` and ``m'`` interpolated linearly on ``G`` grid points, the stationarity condition of the IEKF's
    MAP objective, ``F(v) = r (v^- - v) + P c m'(s) . (z - m(s))`` (``s = c v``, ``c = t_n / T_nom``; the fixed
    points of the Gauss-Newton map are its roots), is a quadratic in ``w`` inside each grid cell ``k``
    (``s = (k + w) / (G - 1)``): ``F = a0 + a1 w + a2 w^2`` with

        a0 = r (v^- - k h) + P c m'_k . e_k,  a1 = -r h + P c (dm'_k . e_k - m'_k . dm_k),  a2 = -P c dm'_k . dm_k,

    ``h = 1 / ((G - 1) c)``, ``e_k = z - m_k`` and ``dm_k``, ``dm'_k`` the cell's increments. So no iteration
    is needed once the cell is known: ``F`` at the grid nodes of ``2 window + 1`` cells around the prior's cell
    shows at once a cell where ``F`` crosses from + to - (the stable fixed point the iteration converges to; the
    one nearest the centre when several), or the clipped fixed points ``s = 0`` (``F(0) <= 0``) and ``s = 1``
    (``F(1) >= 0``), and its root is ``w = 2 a0 / (sqrt(a1^2 - 4 a0 a2) - a1)``, the root where ``F`` decreases. Without one in the window (a
    phase that jumped, a badly fitting model), the next window is centred on the secant root through the
    window's ends inside a bracket of the root (else its midpoint); every window excludes itself from the
    bracket, so this ends. Each filter stops at its own root. The root is computed with its graph, so gradients
    are the implicit ones (``dv/dtheta = -(dF/dtheta) / F'``). Same covariance update as :func:`iekf_phase_update`.

    Args:
        speed, variance, elapsed, observation, duration, noise_variance, process_noise: as
            :func:`iekf_phase_update`.
        table: per grid point of every model ``[m | m' | m_{k+1} - m_k | m'_{k+1} - m'_k]``, model ``a``'s rows
            ``a G ... a G + G - 1`` (``ModelTables.mean``).
        grid_offset: first row of each model, ``a G``.
        window: cells searched on each side of the centre per pass.
        max_iter: at most this many passes (the result of the last one otherwise).
        scan: :func:`scan_table` of ``table`` (made here when None).

    Returns:
        :class:`PhaseFilterResult` (``iterations``: the passes that ran).

    Shape:
        speed, variance: (*B, M); elapsed: (*B,) or (*B, M); observation: (*B, D); table: (M*G, 4D);
        grid_offset: (M,).
    """
    if elapsed.dim() == speed.dim() - 1:
        elapsed = elapsed.unsqueeze(-1)
    M, D = grid_offset.shape[0], observation.shape[-1]
    G = table.shape[0] // M
    width = 2 * window + 1
    one, zero, minus_one, big, far = _search_constants(speed.dtype, speed.device)
    ratio = elapsed / duration
    tiny = torch.finfo(speed.dtype).tiny
    moving, safe = ratio > 0, ratio.clamp_min(tiny)
    v_max = torch.where(moving, safe.reciprocal(), far)  # as iekf_phase_update: 1e6 before any time has elapsed
    v_prior, p_prior, r = speed, variance + process_noise, noise_variance
    obs = observation.unsqueeze(-2)
    h = ((G - 1) * safe).reciprocal()  # v per grid cell
    pc, rh = p_prior * ratio, r * h
    # The search works on values only (the root in the final cell is recomputed with its graph). F(v^-) says
    # which way the MAP objective descends from the prior; the fixed point is its first + to - crossing that way.
    rvp = r * v_prior  # with its graph: a0 below
    rv, rhv, pcv, zv = (_value(x) for x in (rvp, rh, pc, obs))
    u0 = (_value(v_prior) * ratio).clamp(0.0, 1.0) * (G - 1)  # the prior in grid units
    k0 = u0.long().clamp_(max=G - 2)
    row = torch.nn.functional.embedding(k0 + grid_offset, table)
    md = torch.addcmul(row[..., : 2 * D], (u0 - k0).unsqueeze(-1), row[..., 2 * D :])
    # F(v^-) = P c m' . (z - m) > 0: v grows (P c > 0 once time has elapsed; before, the prior is kept anyway)
    right = (md[..., D:] * (zv - md[..., :D])).sum(-1) > 0
    sign = torch.where(right, one, minus_one)
    # sign F at node q, sign (rv - rh q + pc m'_q . (z - m_q)), is one product [m'_q | -m'_q . m_q | -q | e_q] . u
    # + sign rv with u = sign [pc z | pc | rh | BIG] (the scan table's rows; one batched product for the window's
    # nodes); e_q = -1 at the last node and +1 at the first make it -BIG at the clipped end ahead (s = 1 going up,
    # s = 0 going down): the scan stops there
    if scan is None:  # (hot paths pass it: ModelTables.mean_scan)
        scan = scan_table(table, M)
    u = torch.cat([pcv.unsqueeze(-1) * zv, torch.stack([pcv, rhv, big.expand_as(pcv)], -1)], -1) * sign.unsqueeze(-1)
    step = sign.long()  # cells per node ahead: +1 up, -1 down
    search = (sign * rv, u, grid_offset)
    cell, hit = _first_crossing(scan, G, k0, right, step, width, *search)
    iterations = 1
    # Not within the window: scan on from its last node, wider (8 windows, then every node: at most three passes),
    # only the few filters left (gathered; the whole batch when tracing).
    widths = (8 * width, G)
    if torch.jit.is_tracing():
        end = k0
        for wider in widths:
            if iterations >= max_iter or bool(hit.all()):
                break
            if iterations == 1:
                search = (search[0], search[1].expand(*right.shape, D + 3), search[2].expand(*right.shape))
            end = _last_node(end, right, step, width, G)
            iterations += 1
            far, far_hit = _first_crossing(scan, G, end, right, step, wider, *search)
            cell, hit, width = torch.where(hit, cell, far), hit | far_hit, wider
    elif iterations < max_iter and not bool(hit.all()):
        # the filters left, gathered once (flat indices ``left``); only the cells found go back to the batch
        left = torch.nonzero(~hit.reshape(-1)).squeeze(-1)
        end, rgt, stp, srv = (x.reshape(-1).index_select(0, left) for x in (k0, right, step, search[0]))
        uu = search[1].reshape(-1, D + 3).index_select(0, left)
        off = grid_offset.index_select(0, torch.remainder(left, M))
        cell_flat = cell.reshape(-1)
        for wider in widths:
            iterations += 1
            end = _last_node(end, rgt, stp, width, G)
            far, far_hit = _first_crossing(scan, G, end, rgt, stp, wider, srv, uu, off)
            cell_flat = cell_flat.index_copy(0, left, far)
            if wider == G or iterations >= max_iter or bool(far_hit.all()):
                break
            keep = torch.nonzero(~far_hit).squeeze(-1)
            left, end, rgt, stp, srv, uu, off = (x.index_select(0, keep) for x in (left, end, rgt, stp, srv, uu, off))
            width = wider
        cell = cell_flat.view_as(cell)
    # the root inside the cell found (in [0, G - 2]: a node above k0 >= 0 less one, or one at most k0 <= G - 2),
    # with its graph
    rows = torch.nn.functional.embedding(cell + grid_offset, table)
    mk, dmk, inc, dinc = rows[..., :D], rows[..., D : 2 * D], rows[..., 2 * D : 3 * D], rows[..., 3 * D :]
    e = obs - mk
    kf = cell.to(speed.dtype)
    a0 = rvp - rh * kf + pc * (dmk * e).sum(-1)
    a1 = pc * ((dinc * e).sum(-1) - (dmk * inc).sum(-1)) - rh
    a2 = pc * (dinc * inc).sum(-1)  # minus the quadratic coefficient
    denom = (a1 * a1 + 4.0 * a0 * a2).clamp_min(0.0).sqrt() - a1
    positive = denom > 0
    w = torch.where(positive, 2.0 * a0 / torch.where(positive, denom, one), zero).clamp(0.0, 1.0)
    clipped_end = (cell == G - 2) & (a0 + a1 > a2)  # F(1) > 0: clipped at s = 1
    w = torch.where(clipped_end, one, w)
    v_i = torch.where(moving, (kf + w) / (G - 1) * v_max, v_prior)  # s v_max: exactly v_max at s = 1

    # Covariance with the Jacobian at the final estimate (m, m' of the same cell), as in iekf_phase_update.
    wd = w.unsqueeze(-1)
    jac = torch.addcmul(dmk, wd, dinc) * ratio.unsqueeze(-1)  # m' at the estimate; m only where clipped
    denom = torch.addcmul(r, p_prior, (jac * jac).sum(-1))
    p_post = p_prior * r / denom
    # The projected gain's extra variance where the estimate is clipped. At an interior fixed point the
    # unconstrained update returns it (v_unc = v), so there is none: only the clipped ends compute it (a large
    # batch always has some: no test; elsewhere the where below adds exactly zero)
    if cell.numel() > 64 or bool((clipped_end | (cell == 0) & (a0 < 0)).any()):
        innovation = obs - torch.addcmul(mk, wd, inc) - jac * (v_prior - v_i).unsqueeze(-1)
        jnu = (jac * innovation).sum(-1)
        v_unc = v_prior + p_prior * jnu / denom
        excess = torch.minimum(torch.maximum(v_unc, zero), v_max) - v_unc
        nu_s_nu = ((innovation * innovation).sum(-1) - p_prior * jnu**2 / denom) / r
        clipped = (excess != 0) & (nu_s_nu > tiny)
        p_post = p_post + torch.where(clipped, excess**2 / torch.where(clipped, nu_s_nu, one), zero)
    return PhaseFilterResult(v_i, p_post, (v_i * ratio).clamp(0.0, 1.0), iterations)


def scan_table(table: Tensor, n_models: int) -> Tensor:
    """The search table of :func:`iekf_phase_update_table` (``ModelTables.mean_scan``): the rows
    ``[m'_q | -m'_q . m_q | -k | e_q]`` of every grid node ``q`` (``k`` its index in its model's grid, ``e_q`` +1 at
    the first node, -1 at the last, else 0) from the table ``[m | m' | ...]``, laid out so that every window of
    nodes the search reads is one contiguous block of rows, upwards or downwards: the models' rows in order with
    ``G`` zero rows before and after, then all of that again in reverse order.

    Node ``q`` of model ``a`` is row ``G + a G + q``, and row ``2 n - 1 - (G + a G + q)`` of the reversed half
    (``n = (M + 2) G`` rows per half).

    Shape:
        table: (M*G, 4D) -> (2 (M + 2) G, D + 3).
    """
    D = table.shape[-1] // 4
    G = table.shape[0] // n_models
    m, dm = table[:, :D], table[:, D : 2 * D]
    k = torch.arange(G, dtype=table.dtype, device=table.device)
    ends = torch.zeros(G, dtype=table.dtype, device=table.device)
    ends[0], ends[-1] = 1.0, -1.0
    nodes = torch.stack([-k, ends], -1).repeat(n_models, 1)
    rows = torch.cat([dm, -(dm * m).sum(-1, keepdim=True), nodes], -1)
    pad = rows.new_zeros(G, D + 3)
    half = torch.cat([pad, rows, pad])
    return torch.cat([half, half.flip(0)])


def _first_crossing(scan, G, k, right, step, width, srv, u, offset):
    """The cell before the first of the ``width`` grid nodes ahead of cell ``k`` (nodes ``k + 1 ...`` upwards
    where ``right``, ``k, k - 1 ...`` downwards) where ``F`` has lost the sign it has at the prior, or reached the
    clipped end; and whether there is one. Returns ``(cell, hit)`` (``cell = k`` without one).

    ``F`` times its sign at the prior at the window's nodes is ``scan[q] . u + srv`` (:func:`scan_table`): one
    embedding reads each window's rows as one block, one batched matrix product gives every node's value once, so
    no crossing is lost to round-off. The window may run past the model's clipped end (into the padding or the
    next model's rows): the end node is a crossing, so nothing past it is ever chosen.

    Shape: k, right, step (+1 or -1, long), srv: (*L); u: (*L, D + 3); offset: the first row of each filter's model,
    broadcastable to (*L) -> (*L), (*L).
    """
    F = u.shape[-1]
    n = scan.shape[0] // 2  # rows of one direction
    ok = k + offset
    start = torch.where(right, ok + (G + 1), (2 * n - 1 - G) - ok)
    windows = scan.as_strided((2 * n - width + 1, width * F), (F, 1))  # row i: rows i ... i + width - 1
    rows = torch.nn.functional.embedding(start, windows)  # (*L, width F)
    products = (srv.reshape(-1, 1, 1), rows.view(-1, width, F), u.reshape(-1, F, 1))
    if rows.numel() < _BMM_THEN_ADD:  # one op
        sf = torch.baddbmm(*products)
    else:  # bmm, then the add: the same values (the kernel adds the bias after the product) in a third to half the
        # time of baddbmm's batched path on these shapes (1,320 filters x 17 nodes: 101 -> 98 us; 100 x 136: 115 -> 33)
        sf = torch.bmm(products[1], products[2]).add_(products[0])
    sf = sf.view(start.shape + (width,))
    crossed = sf <= 0
    if torch.compiler.is_compiling():  # inductor cannot generate a max reduction over bool
        first, hit = crossed.to(torch.uint8).argmax(-1), crossed.any(-1)
    else:
        hit, first = crossed.max(-1)  # the first True (max returns the first maximum), and any
    return k + step * first, hit


def _last_node(k, right, step, width, G):
    """The last node a window of ``width`` nodes from cell ``k`` reads, the next window's ``k`` (``k + width`` up,
    ``k - width + 1`` down; kept in ``[0, G - 2]``, which it only leaves when ``F`` is NaN).

    Shape: k, right, step: (*L) -> (*L).
    """
    return (k + step * (width - 1) + right.long()).clamp_(0, G - 2)


#: search windows of at least this many cells take bmm and an add (see :func:`_first_crossing`)
_BMM_THEN_ADD = 4096


_SEARCH: dict = {}


def _search_constants(dtype: torch.dtype, device: torch.device):
    """Scalars of :func:`iekf_phase_update_table`, made once per (dtype, device): 1, 0, -1, BIG, 1e6."""
    key = (dtype, device)
    if key not in _SEARCH:
        f = dict(dtype=dtype, device=device)
        # BIG: far beyond any |F| (it marks the clipped ends in the search's product), finite in float32
        _SEARCH[key] = (torch.ones((), **f), torch.zeros((), **f), torch.full((), -1.0, **f),
                        torch.full((), 1e30, **f), torch.full((), 1e6, **f))
    return _SEARCH[key]
