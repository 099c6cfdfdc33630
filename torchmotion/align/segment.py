"""Segmentation of a raw recording by one manually segmented reference demonstration (paper III-A-1).

DTW of the recording (query) against the reference, ``symmetric2`` (slope constraint 0), squared
Euclidean cost, start free along the query (``D(i, 0) = d(i, 0)``) and end free along it: every local
minimum of the last column ``D(., Tr-1)`` is a candidate match ending at query sample ``i2``; the start
``i1`` of its optimal path is carried along by the DTW solver.

The paper keeps every minimum. On a real recording the last column also dips at small, noisy minima
(inside a rest, half-way into a repetition), so the candidates are filtered, in this order:

1. **cost**: the normalised cost ``D(i2, Tr-1) / (i2 - i1 + 1 + Tr)`` (symmetric2's normaliser: about the
   mean squared error per aligned sample pair) must be at most ``max_cost``. The default is
   ``max_cost_ratio`` (0.25) times the normalised cost of matching the reference against its own
   first sample held still, i.e. a match must be much closer to the reference than standing still is.
2. **duration**: ``i2 - i1 + 1`` between ``min_duration`` and ``max_duration`` times the reference's
   length (defaults 0.5 and 2: a demonstration at half or double the reference's speed).
3. **overlap**: candidates are taken lowest accumulated cost ``D(i2, Tr-1)`` first and any candidate
   overlapping an already kept match is dropped (non-maximum suppression): one match per
   demonstration. The raw cost ranks, not the normalised one: when the reference ends in a rest
   posture, extending a match into the following rest adds little cost per sample, so the
   normalised cost (which divides by the length) would prefer the match that swallows the rest,
   while the raw cost keeps rising along the rest and its lowest dip is the true end.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchmotion.functional.dtw import dtw, local_minima

__all__ = ["Match", "segment"]


@dataclass(frozen=True)
class Match:
    """One demonstration found in a recording.

    Attributes:
        start: first sample (inclusive) in the recording.
        end: one past the last sample (exclusive), as :class:`torchmotion.data.Segment`.
        cost: normalised DTW cost (mean squared error per aligned pair, degrees squared).
    """

    start: int
    end: int
    cost: float

    def __len__(self) -> int:
        return self.end - self.start


def _values_and_names(x, what: str):
    if isinstance(x, torch.Tensor):
        return x, None
    values = getattr(x, "values", None)
    if not isinstance(values, torch.Tensor):
        raise ValueError(f"{what} must be a (T, D) tensor, a Recording or a Demonstration; got {type(x).__name__}")
    return values, tuple(getattr(x, "joint_names", ()) or ()) or None


def _check_inputs(recording, reference):
    query, q_names = _values_and_names(recording, "recording")
    ref, r_names = _values_and_names(reference, "reference")
    source = getattr(recording, "source", None) or "recording"
    if q_names is not None and r_names is not None and q_names != r_names:
        missing = [n for n in r_names if n not in q_names]
        if missing:
            raise ValueError(f"{source}: reference joints {missing} not in the recording's {list(q_names)}")
        query = query[:, [q_names.index(n) for n in r_names]]
    for name, x in (("recording", query), ("reference", ref)):
        if x.ndim != 2:
            raise ValueError(f"{name} must have shape (T, D); got {tuple(x.shape)}")
        if not x.is_floating_point():
            raise ValueError(f"{name} must be floating point; got {x.dtype}")
        bad = ~torch.isfinite(x).all(-1)
        if bool(bad.any()):
            raise ValueError(f"{name} has NaN or infinite values at sample(s) {torch.nonzero(bad).flatten()[:10].tolist()}")
    if query.shape[1] != ref.shape[1]:
        raise ValueError(
            f"{source}: recording has {query.shape[1]} joints, reference {ref.shape[1]} (need the same joints)"
        )
    if ref.shape[0] < 2:
        raise ValueError(f"reference must hold at least 2 samples; got {ref.shape[0]}")
    if query.shape[0] < ref.shape[0]:
        raise ValueError(
            f"{source}: recording has {query.shape[0]} samples, fewer than the reference's {ref.shape[0]}; "
            "segmenting needs a recording at least as long as the reference"
        )
    if bool((ref.amax(0) - ref.amin(0) <= 1e-9 * (1 + ref.abs().amax())).all()):
        raise ValueError("reference is constant over time: a demonstration must move")
    return query, ref.to(query.dtype)


def segment(
    recording,
    reference,
    max_cost: float | None = None,
    max_cost_ratio: float = 0.25,
    min_duration: float = 0.5,
    max_duration: float = 2.0,
) -> list[Match]:
    """Find every demonstration of ``reference`` in ``recording``.

    Args:
        recording: ``(T, D)`` tensor or :class:`~torchmotion.data.Recording` (its columns are matched to
            the reference's ``joint_names`` when both carry names).
        reference: ``(T_ref, D)`` tensor or :class:`~torchmotion.data.Demonstration`.
        max_cost: largest accepted normalised cost (degrees squared); default from ``max_cost_ratio``.
        max_cost_ratio: default ``max_cost`` as a fraction of the normalised cost of the reference
            against its own first sample held for ``T_ref`` samples.
        min_duration, max_duration: accepted match length as multiples of ``T_ref``.

    Returns:
        Matches sorted by start; an empty list when none passes the filters.

    Raises:
        ValueError: reference longer than the recording, constant reference, NaN/inf samples,
            different joints.

    Shape:
        recording ``(T, D)``, reference ``(T_ref, D)``.
    """
    query, ref = _check_inputs(recording, reference)
    Tr = ref.shape[0]
    res = dtw(query, ref, "symmetric2", open_begin=True, open_end=True, along="query")
    ends = torch.nonzero(local_minima(res.end_costs)).flatten()
    if max_cost is None:
        still = ref[:1].expand(Tr, -1)
        baseline = float(dtw(still, ref, "symmetric2").cost) / (2 * Tr)
        max_cost = max_cost_ratio * baseline
    candidates = []
    for i2 in ends.tolist():
        i1 = int(res.end_starts[i2])
        length = i2 - i1 + 1
        cost = float(res.end_costs[i2]) / (length + Tr)
        if cost <= max_cost and min_duration * Tr <= length <= max_duration * Tr:
            candidates.append((float(res.end_costs[i2]), Match(start=i1, end=i2 + 1, cost=cost)))
    kept: list[Match] = []
    for _, m in sorted(candidates, key=lambda c: c[0]):
        if all(m.end <= k.start or m.start >= k.end for k in kept):
            kept.append(m)
    return sorted(kept, key=lambda m: m.start)
