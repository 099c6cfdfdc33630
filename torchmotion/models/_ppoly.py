"""PPCA's spline tables as per-interval cubic polynomials: the same curves in about a third of the tensor ops.

:func:`torchmotion.functional.interpolation.cubic_spline_evaluate` evaluates the natural cubic spline from its
values and second derivatives at the knots (two gathers of each, ~25 small ops). The online filter and the
likelihoods evaluate ``H(s)``, ``b(s)`` for a handful of phases at 100 Hz, where each op's fixed cost dominates,
so the models convert the tables once into the power form of each interval, with ``B = (s - s_i) / h_i``:

.. math::

    S(s) = c_0 + c_1 B + c_2 B^2 + c_3 B^3,\\quad c_0 = y_i,\\; c_1 = y_{i+1} - y_i - \\tfrac{h^2}{6}(2 M_i + M_{i+1}),
    \\; c_2 = \\tfrac{h^2}{2} M_i,\\; c_3 = \\tfrac{h^2}{6}(M_{i+1} - M_i),

(expanding ``A y_i + B y_{i+1} + h^2/6 [(A^3 - A) M_i + (B^3 - B) M_{i+1}]`` with ``A = 1 - B``), and
``dS/ds = (c_1 + 2 c_2 B + 3 c_3 B^2) / h``. Linear interpolation is the case ``M = 0`` without the cubic terms.
Evaluation is one gather of the coefficient rows and Horner's rule; on an evenly spaced grid (PPCA's) the
interval index is ``floor(s (N - 1))`` instead of a search. Outside the knots the end polynomials extrapolate, as
the reference functions do. Tested equal to them.
"""

from __future__ import annotations

import torch

__all__ = ["SplineTable"]


class SplineTable:
    """Per-interval power-form coefficients of one or several stacked spline tables.

    Args:
        knots: strictly increasing knots ``(N,)``.
        values: tables at the knots ``(*V, N, C)``.
        second: natural-spline second derivatives ``(*V, N, C)``, or ``None`` for linear interpolation.

    Shape:
        :meth:`evaluate` takes ``s`` ``(*S)`` (no table axes) or ``(*B, *V, T)`` and returns ``(..., C)``.
    """

    def __init__(self, knots: torch.Tensor, values: torch.Tensor, second: torch.Tensor | None) -> None:
        N = knots.shape[0]
        knots = knots.to(values.dtype)
        h = knots.diff()  # (N - 1,)
        y0, y1 = values[..., :-1, :], values[..., 1:, :]
        if second is None:
            coef = [y0, y1 - y0]
        else:
            m0, m1 = second[..., :-1, :], second[..., 1:, :]
            h2 = (h * h)[:, None]
            coef = [y0, y1 - y0 - h2 / 6.0 * (2.0 * m0 + m1), 0.5 * h2 * m0, h2 / 6.0 * (m1 - m0)]
        self.degree = len(coef) - 1
        self.table_shape = tuple(values.shape[:-2])
        C = values.shape[-1]
        V = 1
        for v in self.table_shape:
            V *= v
        # rows (V * (N - 1), (degree + 1) * C): one index_select fetches every coefficient of an interval
        self.rows = torch.stack(coef, -2).reshape(V * (N - 1), (self.degree + 1) * C).contiguous()
        self.knots, self.inv_h, self.n_intervals, self.n_columns = knots, h.reciprocal(), N - 1, C
        # evenly spaced up to rounding (a float32 linspace is not exactly even): locate by floor(s (N - 1))
        tol = 100 * torch.finfo(values.dtype).eps
        self.uniform = bool(((h - h.mean()).abs() <= tol * h.mean()).all())
        self.start = float(knots[0])
        self.scale = float((N - 1) / (knots[-1] - knots[0]))

    def _locate(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n = self.n_intervals
        if self.uniform:
            x = (s - self.start) * self.scale  # knot units
            idx = x.detach().floor().clamp(0, n - 1)
            return idx.long(), x - idx
        idx = (torch.searchsorted(self.knots, s.detach().contiguous(), right=True) - 1).clamp(0, n - 1)
        return idx, (s - self.knots[idx]) * self.inv_h[idx]

    def evaluate(self, s: torch.Tensor, derivative: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Values (and ``d/ds``) of the splines at ``s``; returns ``(value, derivative or None)``."""
        idx, B = self._locate(s)
        if self.table_shape:  # the *V axes of the phases pick the table
            nv = len(self.table_shape)
            V = 1
            for v in self.table_shape:
                V *= v
            offset = (torch.arange(V, device=idx.device) * self.n_intervals).reshape(*self.table_shape, 1)
            if s.shape[-1 - nv:-1] != self.table_shape:
                raise ValueError(f"phases {tuple(s.shape)} must be (*B, *V, T) with V={self.table_shape}")
            flat = (idx + offset).reshape(-1)
        else:
            flat = idx.reshape(-1)
        c = self.rows.index_select(0, flat).reshape(*idx.shape, self.degree + 1, self.n_columns).unbind(-2)
        B = B.unsqueeze(-1)
        if self.degree == 1:
            value = torch.addcmul(c[0], B, c[1])
            if not derivative:
                return value, None
            return value, c[1] * self._inv_h(idx).unsqueeze(-1)
        inner = torch.addcmul(c[2], B, c[3])
        value = torch.addcmul(c[0], B, torch.addcmul(c[1], B, inner))
        if not derivative:
            return value, None
        slope = torch.addcmul(c[1], B, torch.addcmul(2.0 * c[2], B, 3.0 * c[3]))
        return value, slope * self._inv_h(idx).unsqueeze(-1)

    def _inv_h(self, idx: torch.Tensor) -> torch.Tensor:
        if self.uniform:
            return torch.full(idx.shape, self.scale, dtype=self.rows.dtype, device=idx.device)
        return self.inv_h[idx]
