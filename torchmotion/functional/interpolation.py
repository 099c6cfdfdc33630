"""Phase-continuous evaluation of gridded model tables: natural cubic splines and linear interpolation.

PPCA is learned on a grid ``s_k`` (DESIGN.md section 1); its ``H(s)``, ``b(s)`` between grid points come from a
natural cubic spline through the grid values (second derivative zero at both ends), and ``dH/ds``, ``db/ds`` from
the derivative of the same spline. On each interval ``[s_i, s_{i+1}]`` with ``h = s_{i+1} - s_i``,
``A = (s_{i+1} - s) / h``, ``B = 1 - A`` and second derivatives ``M`` at the knots:

.. math::

    S(s) = A y_i + B y_{i+1} + \\frac{h^2}{6}\\big[(A^3 - A) M_i + (B^3 - B) M_{i+1}\\big].

Tables may be stacked (one per model) so a batch of phases ``(*B, *V, T)`` is evaluated against every table at
once: the ``*V`` axes of the phases pick the table.
"""

from __future__ import annotations

import torch

__all__ = ["natural_cubic_spline", "cubic_spline_evaluate", "linear_interpolate"]


def natural_cubic_spline(knots: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """Second derivatives at the knots of the natural cubic spline through ``values``.

    Args:
        knots: strictly increasing knot positions.
        values: tables of values at the knots (the knot axis is second from last).

    Returns:
        Second derivatives ``M`` at the knots, zero at both ends.

    Shape:
        ``knots`` ``(N,)``, ``values`` ``(*V, N, C)``; returns ``(*V, N, C)``.
    """
    N = knots.shape[0]
    if values.shape[-2] != N:
        raise ValueError(f"natural_cubic_spline: values {tuple(values.shape)} need {N} knots on axis -2")
    if N < 3:
        return torch.zeros_like(values)
    h = knots.diff().to(values.dtype)
    if not bool((h > 0).all()):
        raise ValueError("natural_cubic_spline: knots must be strictly increasing")
    slope = values.diff(dim=-2) / h[:, None]  # (*V, N-1, C)
    rhs = 6.0 * slope.diff(dim=-2)  # (*V, N-2, C)
    # Tridiagonal SPD system for the interior second derivatives, factored once by Cholesky.
    A = torch.diag(2.0 * (h[:-1] + h[1:])) + torch.diag(h[1:-1], 1) + torch.diag(h[1:-1], -1)
    L = torch.linalg.cholesky(A)
    interior = torch.cholesky_solve(rhs, L)
    zero = torch.zeros_like(values[..., :1, :])
    return torch.cat([zero, interior, zero], dim=-2)


def _locate(knots: torch.Tensor, s: torch.Tensor, table_dims: int):
    """Interval index and local coordinates; phases (*B, *V, T) are flattened to (Bflat, Vn, T)."""
    N = knots.shape[0]
    knots = knots.to(s.dtype)
    idx = (torch.searchsorted(knots, s.detach().contiguous(), right=True) - 1).clamp(0, N - 2)
    x0, x1 = knots[idx], knots[idx + 1]
    h = x1 - x0
    B = (s - x0) / h
    return idx, h, B


def _gather(values: torch.Tensor, idx: torch.Tensor, table_dims: int) -> tuple[torch.Tensor, torch.Tensor]:
    """values (*V, N, C) at idx (*B, *V, T) and idx + 1 -> (*B, *V, T, C) each."""
    N, C = values.shape[-2:]
    V = values.shape[:-2]
    if table_dims == 0:
        flat = idx.reshape(-1)
        lo = values.index_select(0, flat).reshape(*idx.shape, C)
        hi = values.index_select(0, flat + 1).reshape(*idx.shape, C)
        return lo, hi
    Vn = 1
    for v in V:
        Vn *= v
    table = values.reshape(Vn * N, C)
    offset = (torch.arange(Vn, device=idx.device) * N).reshape(*V, 1)
    flat = (idx + offset).reshape(-1)
    lo = table.index_select(0, flat).reshape(*idx.shape, C)
    hi = table.index_select(0, flat + 1).reshape(*idx.shape, C)
    return lo, hi


def _check(knots: torch.Tensor, values: torch.Tensor, s: torch.Tensor) -> int:
    table_dims = values.dim() - 2
    if values.dim() < 2 or values.shape[-2] != knots.shape[0]:
        raise ValueError(f"interpolation: values {tuple(values.shape)} must be (*V, N, C) with N={knots.shape[0]}")
    if table_dims and (s.dim() < table_dims + 1 or s.shape[-1 - table_dims : -1] != values.shape[:-2]):
        raise ValueError(
            f"interpolation: phases {tuple(s.shape)} must be (*B, *V, T) with V={tuple(values.shape[:-2])}"
        )
    return table_dims


def cubic_spline_evaluate(
    knots: torch.Tensor, values: torch.Tensor, second: torch.Tensor, s: torch.Tensor, derivative: bool = True
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Value and first derivative of natural cubic splines at phases ``s``.

    Args:
        knots: knot positions. values: tables at the knots. second: from :func:`natural_cubic_spline`.
        s: query phases (outside the knots the end cubic is extrapolated; callers validate ranges).
        derivative: also return ``dS/ds``.

    Returns:
        ``(value, derivative)`` (derivative ``None`` when not asked).

    Shape:
        ``knots`` ``(N,)``; ``values``, ``second`` ``(*V, N, C)``; ``s`` ``(*S)`` when ``V`` is empty, else
        ``(*B, *V, T)``; returns ``(*S, C)`` or ``(*B, *V, T, C)``.
    """
    table_dims = _check(knots, values, s)
    idx, h, B = _locate(knots, s, table_dims)
    y0, y1 = _gather(values, idx, table_dims)
    m0, m1 = _gather(second, idx, table_dims)
    h, B = h.unsqueeze(-1), B.unsqueeze(-1)
    A = 1.0 - B
    value = A * y0 + B * y1 + (h * h / 6.0) * ((A**3 - A) * m0 + (B**3 - B) * m1)
    if not derivative:
        return value, None
    dvalue = (y1 - y0) / h + (h / 6.0) * ((1.0 - 3.0 * A * A) * m0 + (3.0 * B * B - 1.0) * m1)
    return value, dvalue


def linear_interpolate(
    knots: torch.Tensor, values: torch.Tensor, s: torch.Tensor, derivative: bool = True
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Piecewise-linear interpolation and its (piecewise-constant) derivative.

    Shape:
        as :func:`cubic_spline_evaluate`.
    """
    table_dims = _check(knots, values, s)
    idx, h, B = _locate(knots, s, table_dims)
    y0, y1 = _gather(values, idx, table_dims)
    h, B = h.unsqueeze(-1), B.unsqueeze(-1)
    value = y0 + B * (y1 - y0)
    return value, ((y1 - y0) / h if derivative else None)
