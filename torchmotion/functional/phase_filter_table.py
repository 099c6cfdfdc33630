"""The IEKF phase-speed update for mean trajectories tabulated on a grid: the fixed point in closed form.

The predictor's means are piecewise linear on ``G`` grid points per model (``ModelTables.mean``), so the fixed-point
condition of :func:`~torchmotion.functional.phase_filter.iekf_phase_update` is an exact quadratic inside each grid
cell: a search over grid nodes finds the cell, and the root is solved there (the same fixed point, the same implicit
gradient, no iteration; see :func:`iekf_phase_update_table`). Split from ``phase_filter`` (the textbook iterated
update, its constrained gain and its covariance), whose result type and conventions it shares.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchmotion.functional._constants import cached
from torchmotion.functional.phase_filter import PhaseFilterResult, _value

__all__ = ["iekf_phase_update_table", "scan_table"]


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
    with_phase: bool = True,
) -> PhaseFilterResult:
    """``iekf_phase_update`` for mean trajectories given as piecewise-linear tables: the fixed point exactly.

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
    are the implicit ones (``dv/dtheta = -(dF/dtheta) / F'``). Same covariance update as ``iekf_phase_update``.

    Args:
        speed, variance, elapsed, observation, duration, noise_variance, process_noise: as
            ``iekf_phase_update``.
        table: per grid point of every model ``[m | m' | m_{k+1} - m_k | m'_{k+1} - m'_k]``, model ``a``'s rows
            ``a G ... a G + G - 1`` (``ModelTables.mean``).
        grid_offset: first row of each model, ``a G``.
        window: cells searched on each side of the centre per pass.
        max_iter: at most this many passes (the result of the last one otherwise).
        scan: :func:`scan_table` of ``table`` (made here when None).
        with_phase: False: the result's ``phase`` is None (callers that only read the speed and variance).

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
    # a window of G nodes from any cell reaches the clipped end, a crossing: nothing past it is ever chosen, so no
    # window needs more (and the scan table's padding holds windows of at most G + 1 nodes)
    width = min(2 * window + 1, G)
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
    widths = (min(8 * width, G), G)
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
    return PhaseFilterResult(v_i, p_post, (v_i * ratio).clamp(0.0, 1.0) if with_phase else None, iterations)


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


def _search_constants(dtype: torch.dtype, device: torch.device):
    """Scalars of :func:`iekf_phase_update_table`, made once per (dtype, device): 1, 0, -1, BIG, 1e6."""
    def make():
        f = dict(dtype=dtype, device=device)
        # BIG: far beyond any |F| (it marks the clipped ends in the search's product), finite in float32
        return (torch.ones((), **f), torch.zeros((), **f), torch.full((), -1.0, **f), torch.full((), 1e30, **f),
                torch.full((), 1e6, **f))
    return cached(("iekf_search", dtype, device), make)
