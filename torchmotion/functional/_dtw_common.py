"""Shared plumbing of hard and soft DTW: argument checks, boundary conditions, batch layout.

Internally every DTW runs on a ``(rows, cols, B)`` grid with the flattened batch innermost, so that the
per-row scans (``cumsum``/``cummin``/``logcumsumexp`` along the columns) vectorise across the batch and a
row stays small enough to live in cache. "rows" and "cols" are the query and reference axes, possibly
swapped: the symmetric step patterns are symmetric in the two sequences, so the loop always runs over
the shorter one.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

STEP_PATTERNS = ("symmetric2", "symmetric1", "asymmetric")
#: Step patterns under which DTW(x, y) is the transpose of DTW(y, x) (so rows and cols may be swapped).
SYMMETRIC_PATTERNS = ("symmetric2", "symmetric1")
AXES = ("query", "reference")


@dataclass(frozen=True)
class Boundary:
    """Which relaxations of the Sakoe-Chiba boundary conditions apply, in query/reference terms.

    ``begin`` is ``None`` (path starts at (0, 0)), ``"query"`` (it may start at any (i, 0): the start is
    free along the query, ``D(i, 0) = d(i, 0)``) or ``"reference"`` (any (0, j): ``D(0, j) = d(0, j)``).
    ``end`` is ``None`` (path ends at (Tq-1, Tr-1)), ``"query"`` (at any (i, Tr-1): the last column is
    the end line) or ``"reference"`` (at any (Tq-1, j): the last row is the end line).
    """

    begin: str | None
    end: str | None


def parse_boundary(open_begin: bool, open_end: bool, along) -> Boundary:
    if isinstance(along, str):
        begin_along = end_along = along
    else:
        try:
            begin_along, end_along = along
        except (TypeError, ValueError):
            raise ValueError(
                f"along must be 'query', 'reference' or a pair (begin_axis, end_axis); got {along!r}"
            ) from None
    for name in (begin_along, end_along):
        if name not in AXES:
            raise ValueError(f"along must name 'query' or 'reference'; got {name!r}")
    return Boundary(begin=begin_along if open_begin else None, end=end_along if open_end else None)


def check_pattern(step_pattern: str) -> None:
    if step_pattern not in STEP_PATTERNS:
        raise ValueError(f"step_pattern must be one of {STEP_PATTERNS}; got {step_pattern!r}")


def check_pair(query: torch.Tensor, reference: torch.Tensor, check_finite: bool = True):
    """Validate a query/reference pair and broadcast their batch shapes.

    Returns:
        ``(query, reference, batch_shape)`` with both batch shapes expanded to ``batch_shape``.
    """
    for name, x in (("query", query), ("reference", reference)):
        if not isinstance(x, torch.Tensor):
            raise ValueError(f"{name} must be a torch.Tensor of shape (*B, T, D); got {type(x).__name__}")
        if x.ndim < 2:
            raise ValueError(f"{name} must have shape (*B, T, D); got shape {tuple(x.shape)}")
        if not x.is_floating_point():
            raise ValueError(f"{name} must be floating point (float32 or float64); got {x.dtype}")
        if x.shape[-2] < 1:
            raise ValueError(f"{name} must hold at least one sample; got shape {tuple(x.shape)}")
        if check_finite and not bool(torch.isfinite(x).all()):
            raise ValueError(f"{name} contains NaN or infinite values")
    if query.shape[-1] != reference.shape[-1]:
        raise ValueError(
            f"query and reference must have the same number of joints D; got query {tuple(query.shape)} "
            f"and reference {tuple(reference.shape)}"
        )
    if query.dtype != reference.dtype or query.device != reference.device:
        raise ValueError(
            f"query and reference must share dtype and device; got {query.dtype}/{query.device} and "
            f"{reference.dtype}/{reference.device}"
        )
    try:
        batch_shape = torch.broadcast_shapes(query.shape[:-2], reference.shape[:-2])
    except RuntimeError:
        raise ValueError(
            f"batch shapes of query {tuple(query.shape)} and reference {tuple(reference.shape)} do not broadcast"
        ) from None
    query = query.expand(*batch_shape, *query.shape[-2:])
    reference = reference.expand(*batch_shape, *reference.shape[-2:])
    return query, reference, batch_shape


def to_inner_batch(x: torch.Tensor) -> torch.Tensor:
    """``(*B, T, D)`` -> ``(T, D, prod(B))`` contiguous (batch innermost)."""
    flat = x.reshape(-1, *x.shape[-2:])
    return flat.permute(1, 2, 0).contiguous()


def local_cost_rows(q_row: torch.Tensor, ref: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """Squared Euclidean cost of one query sample against every reference sample.

    Args:
        q_row: ``(D, B)`` one query sample per batch member.
        ref: ``(C, D, B)`` the reference.
        out: optional ``(C, B)`` buffer.

    Returns:
        ``(C, B)`` ``sum_k (q_k - r_k)^2`` computed from differences (exact for identical samples).
    """
    diff = torch.sub(ref[:, 0], q_row[0], out=out)
    diff.mul_(diff)
    for k in range(1, ref.shape[1]):
        dk = ref[:, k] - q_row[k]
        diff.addcmul_(dk, dk)
    return diff


def local_cost_matrix(query: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """Squared Euclidean local cost ``d(i, j) = ||q_i - r_j||^2``, differentiable.

    Shape:
        query ``(*B, Tq, D)``, reference ``(*B, Tr, D)`` -> ``(*B, Tq, Tr)``.
    """
    # one joint at a time: a reduction over a tiny trailing D is slow, and this keeps memory at (*B, Tq, Tr)
    d = None
    for k in range(query.shape[-1]):
        term = (query[..., :, None, k] - reference[..., None, :, k]).square()
        d = term if d is None else d + term
    return d
