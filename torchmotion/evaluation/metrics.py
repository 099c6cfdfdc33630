"""The study's metrics (section IV) as pure functions with precise counting rules.

Every function here takes plain tensors or Python numbers and returns plain numbers or small dataclasses, so
each rule can be tested on hand-made cases with known answers. The counting rules, as the study counts them:

* **Onsets (IV-A).** A detected onset ``d`` *matches* a labelled segment ``[start, end)`` when
  ``start - tolerance <= d < end`` (inside the labelled segment, or at most ``tolerance`` samples before its
  labelled onset: manual labels are "subject to interpretation"). Each segment is matched by at most one
  detection: the one closest to its labelled onset. That detection is a P+ and contributes ``|d - start|`` to
  the mean absolute onset error; every other detection (a second one inside the same segment, one during a rest)
  is a P-; a segment with no matching detection is an N-. P+, P- and N- are reported as percentages of the
  number of labelled segments, as in the study's table I. So an onset 5 samples late is correct, with error 5.
* **IEKF success (IV-B).** One run per demonstration; a run fails when its phase at the motion's end is below
  0.7. A run is counted once whatever its curve does before the end.
* **Phase curves (IV-B).** The cumulative Euclidean distance between two curves is the sum over the motion's
  samples of their absolute difference; the study reports its average over runs.
* **Intent (IV-C).** Each demonstration gives one instance per progress level; an instance is an onset failure
  (the demonstration's onset was missed), an IEKF failure (onset found, but the estimated phase never reached the
  level) or registered; accuracy = correct / registered, overall = correct / all instances.
* **Prediction (IV-D).** The conditioned mean and the truth after the last conditioning are compared element by
  element over the length of the shorter of the two ("all the elements of the shortest trajectory are used
  exactly once"), in degrees; the negative log predictive density and the share inside the 95 % band are taken
  over the same elements, and the share inside the central band of every nominal level of :data:`NOMINAL`
  (50 / 80 / 95 / 99 %: the reliability diagram). An element is inside the ``q`` band when
  ``|truth - mean| <= z_q std``, ``z_q`` the two-sided standard normal quantile (the band of the moment-matched
  Gaussian).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Sequence

import torch

__all__ = [
    "OnsetCounts",
    "match_onsets",
    "onset_counts",
    "detected_onsets",
    "PhaseRuns",
    "iekf_success",
    "cumulative_distance",
    "IntentTable",
    "ONSET_FAILURE",
    "IEKF_FAILURE",
    "REGISTERED",
    "intent_table",
    "PredictionScore",
    "prediction_score",
    "aggregate_predictions",
    "NOMINAL",
    "z_two_sided",
]

Z95 = 1.959963984540054  # two-sided 95 % quantile of the standard normal
#: The nominal levels of the central bands whose coverage every prediction score counts (reliability diagram).
NOMINAL = (0.5, 0.8, 0.95, 0.99)


def z_two_sided(level: float) -> float:
    """``z`` with ``P(|Z| <= z) = level`` for a standard normal ``Z`` (1.96 at 0.95)."""
    from statistics import NormalDist

    if not 0.0 < float(level) < 1.0:
        raise ValueError(f"a nominal band level must lie in (0, 1), got {level!r}")
    return NormalDist().inv_cdf(0.5 + 0.5 * float(level))


_Z_NOMINAL = tuple(z_two_sided(q) for q in NOMINAL)


# --------------------------------------------------------------------------------------------------- onsets
@dataclass(frozen=True)
class OnsetCounts:
    """Counts of one or many recordings; percentages are of the labelled segments (``n_segments``)."""

    n_segments: int
    true_positives: int
    false_positives: int
    missed: int
    abs_error_sum: float

    @property
    def p_plus(self) -> float:
        return _pct(self.true_positives, self.n_segments)

    @property
    def p_minus(self) -> float:
        return _pct(self.false_positives, self.n_segments)

    @property
    def n_minus(self) -> float:
        return _pct(self.missed, self.n_segments)

    @property
    def mean_abs_error(self) -> float:
        """Mean absolute onset error in samples over the P+ detections (NaN when there are none)."""
        return self.abs_error_sum / self.true_positives if self.true_positives else math.nan

    def __add__(self, other: "OnsetCounts") -> "OnsetCounts":
        return OnsetCounts(*(a + b for a, b in zip(_astuple(self), _astuple(other))))

    def as_dict(self) -> dict:
        out = asdict(self)
        out.update(p_plus=self.p_plus, p_minus=self.p_minus, n_minus=self.n_minus, mean_abs_error=self.mean_abs_error)
        return out


def _astuple(c: OnsetCounts) -> tuple:
    return (c.n_segments, c.true_positives, c.false_positives, c.missed, c.abs_error_sum)


def _pct(a: float, b: float) -> float:
    return 100.0 * a / b if b else math.nan


def match_onsets(
    detections: Sequence[int], segments: Sequence[tuple[int, int]], tolerance: int = 30
) -> list[int | None]:
    """Match detected onsets to labelled segments (rule in the module docstring).

    Args:
        detections: detected onset sample indices of one recording, any order.
        segments: ``(start, end)`` of each labelled segment, end exclusive.
        tolerance: how many samples before a labelled onset a detection may lie and still count.

    Returns:
        For each segment, the matched detection's sample index, or None when the segment was missed.

    Shape:
        detections (P,), segments (S, 2) -> S entries.
    """
    if tolerance < 0:
        raise ValueError(f"tolerance must be >= 0 samples, got {tolerance}")
    matched: list[int | None] = [None] * len(segments)
    for d in sorted(int(x) for x in detections):
        # A detection can only fall in several windows when a tolerance reaches back into the previous
        # segment; it then belongs to the segment whose labelled onset is nearest.
        candidates = [k for k, (s, e) in enumerate(segments) if s - tolerance <= d < e]
        if not candidates:
            continue
        k = min(candidates, key=lambda k: abs(d - segments[k][0]))
        if matched[k] is None or abs(d - segments[k][0]) < abs(matched[k] - segments[k][0]):
            matched[k] = d
    return matched


def onset_counts(
    detections: Sequence[int], segments: Sequence[tuple[int, int]], tolerance: int = 30
) -> OnsetCounts:
    """P+/P-/N- counts and the summed absolute onset error of one recording (see :func:`match_onsets`)."""
    matched = match_onsets(detections, segments, tolerance)
    tp = sum(m is not None for m in matched)
    err = float(sum(abs(m - s) for m, (s, _) in zip(matched, segments) if m is not None))
    return OnsetCounts(len(segments), tp, len(list(detections)) - tp, len(segments) - tp, err)


def detected_onsets(active: torch.Tensor, onset: torch.Tensor) -> list[int]:
    """Onsets a predictor reported: the onset index at every step where ``active`` switches on.

    Args:
        active: whether a motion is active at each step.
        onset: the reported onset sample index at each step (-1 when none).

    Returns:
        The distinct onsets in order of detection.

    Shape:
        active (T,), onset (T,) -> list of P ints.
    """
    active = torch.as_tensor(active, dtype=torch.bool).reshape(-1)
    onset = torch.as_tensor(onset).reshape(-1)
    if active.shape != onset.shape:
        raise ValueError(f"active {tuple(active.shape)} and onset {tuple(onset.shape)} must have the same length")
    previous = torch.cat([active.new_zeros(1), active[:-1]])
    rising = active & ~previous
    return [int(onset[t]) for t in torch.nonzero(rising).reshape(-1).tolist() if int(onset[t]) >= 0]


# --------------------------------------------------------------------------------------------------- phase
@dataclass(frozen=True)
class PhaseRuns:
    runs: int
    failures: int

    @property
    def success_rate(self) -> float:
        return _pct(self.runs - self.failures, self.runs)


def iekf_success(final_phase: torch.Tensor, threshold: float = 0.7) -> PhaseRuns:
    """Count IEKF runs and failures (final phase below ``threshold``); NaN final phases count as failures.

    Shape:
        final_phase (R,) -> counts over R runs.
    """
    final_phase = torch.as_tensor(final_phase).reshape(-1)
    if not final_phase.is_floating_point():
        final_phase = final_phase.double()
    # compare in the curve's own dtype: a float32 phase of exactly 0.7 is a success, not 0.69999998 < 0.7
    failed = ~(final_phase >= torch.tensor(threshold, dtype=final_phase.dtype))  # NaN compares False, so a diverged run fails
    return PhaseRuns(int(final_phase.numel()), int(failed.sum()))


def cumulative_distance(curve: torch.Tensor, reference: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Cumulative Euclidean distance between scalar curves (phase speed or phase), summed over each run's samples.

    Args:
        curve: estimated curves, runs padded to a common length allowed.
        reference: benchmark curves on the same samples.
        mask: which samples belong to each run (True = present); default all.

    Returns:
        One distance per run; average them for the study's figure.

    Shape:
        curve (*B, T), reference (*B, T), mask (*B, T) -> (*B,).
    """
    curve, reference = torch.as_tensor(curve), torch.as_tensor(reference)
    if curve.shape != reference.shape:
        raise ValueError(f"curve {tuple(curve.shape)} and reference {tuple(reference.shape)} differ in shape")
    dist = (curve - reference).abs()
    if mask is None:
        return dist.sum(-1)
    mask = torch.as_tensor(mask, dtype=torch.bool)
    if mask.shape != dist.shape:
        raise ValueError(f"mask {tuple(mask.shape)} must have the shape of the curves {tuple(dist.shape)}")
    return torch.where(mask, dist, torch.zeros_like(dist)).sum(-1)


# --------------------------------------------------------------------------------------------------- intent
ONSET_FAILURE, IEKF_FAILURE, REGISTERED = "onset_failure", "iekf_failure", "registered"


@dataclass(frozen=True)
class IntentTable:
    """The study's table II for one progress level (or pooled over levels)."""

    instances: int
    onset_failures: int
    iekf_failures: int
    registered: int
    correct: int

    @property
    def accuracy(self) -> float:
        """Correct / registered, percent."""
        return _pct(self.correct, self.registered)

    @property
    def overall(self) -> float:
        """Correct / all instances, percent."""
        return _pct(self.correct, self.instances)

    def __add__(self, other: "IntentTable") -> "IntentTable":
        a, b = asdict(self), asdict(other)
        return IntentTable(**{k: a[k] + b[k] for k in a})

    def as_dict(self) -> dict:
        out = asdict(self)
        out.update(accuracy=self.accuracy, overall=self.overall)
        return out


def intent_table(status: Sequence[str], correct: Sequence[bool]) -> IntentTable:
    """Tabulate instances by status; ``correct`` only counts where the status is registered.

    Args:
        status: one of ``ONSET_FAILURE``, ``IEKF_FAILURE``, ``REGISTERED`` per instance.
        correct: whether the estimated motion type matched the truth, per instance.

    Shape:
        status (I,), correct (I,) -> one table.
    """
    status, correct = list(status), [bool(c) for c in correct]
    if len(status) != len(correct):
        raise ValueError(f"status has {len(status)} instances but correct has {len(correct)}")
    unknown = set(status) - {ONSET_FAILURE, IEKF_FAILURE, REGISTERED}
    if unknown:
        raise ValueError(f"unknown instance status {sorted(unknown)}; expected {ONSET_FAILURE}, {IEKF_FAILURE}, {REGISTERED}")
    return IntentTable(
        instances=len(status),
        onset_failures=status.count(ONSET_FAILURE),
        iekf_failures=status.count(IEKF_FAILURE),
        registered=status.count(REGISTERED),
        correct=sum(c for s, c in zip(status, correct) if s == REGISTERED),
    )


# --------------------------------------------------------------------------------------------------- prediction
@dataclass(frozen=True)
class PredictionScore:
    """Sums over the compared elements, so scores of many instances add up before averaging."""

    n: int
    abs_error_sum: float
    nlpd_sum: float
    covered: int
    covered_at: tuple = ()  # elements inside the band of each level of NOMINAL (empty: no std)

    @property
    def mae(self) -> float:
        return self.abs_error_sum / self.n if self.n else math.nan

    @property
    def nlpd(self) -> float:
        return self.nlpd_sum / self.n if self.n else math.nan

    @property
    def coverage(self) -> float:
        return _pct(self.covered, self.n)

    def coverage_at(self) -> dict[float, float]:
        """Percent inside the band of each nominal level of :data:`NOMINAL` (NaN for point predictions)."""
        if not self.covered_at:
            return {q: math.nan for q in NOMINAL}
        return {q: _pct(c, self.n) for q, c in zip(NOMINAL, self.covered_at)}

    def __add__(self, other: "PredictionScore") -> "PredictionScore":
        # a score of no elements (an empty remainder) has no band counts: it adds nothing to them
        a = self.covered_at or (0,) * len(other.covered_at)
        b = other.covered_at or (0,) * len(a)
        return PredictionScore(self.n + other.n, self.abs_error_sum + other.abs_error_sum,
                               self.nlpd_sum + other.nlpd_sum, self.covered + other.covered,
                               tuple(x + y for x, y in zip(a, b)))


def prediction_score(mean: torch.Tensor, truth: torch.Tensor, std: torch.Tensor | None = None) -> PredictionScore:
    """Compare a predicted remainder with the true one over the shorter length.

    Args:
        mean: predicted mean from the sample after the last conditioning on, degrees.
        truth: the true remainder from the same sample on, degrees.
        std: predicted marginal standard deviation (same shape as ``mean``); without it the NLPD is NaN and
            nothing counts as covered (point predictions such as holding the last observation).

    Returns:
        Summed absolute error, summed per-element Gaussian negative log density, count inside the 95 % band and
        the counts inside the bands of :data:`NOMINAL`.

    Shape:
        mean (Lp, D), truth (Lt, D), std (Lp, D) -> scores over min(Lp, Lt) * D elements.
    """
    mean, truth = torch.as_tensor(mean, dtype=torch.float64), torch.as_tensor(truth, dtype=torch.float64)
    if mean.dim() != 2 or truth.dim() != 2 or mean.shape[-1] != truth.shape[-1]:
        raise ValueError(f"mean {tuple(mean.shape)} and truth {tuple(truth.shape)} must be (L, D) with the same D")
    length = min(mean.shape[0], truth.shape[0])
    mean, truth = mean[:length], truth[:length]
    err = (mean - truth).abs()
    if std is None:
        return PredictionScore(err.numel(), float(err.sum()), math.nan, 0)
    std = torch.as_tensor(std, dtype=torch.float64)[:length]
    if std.shape != mean.shape:
        raise ValueError(f"std {tuple(std.shape)} must have the shape of mean {tuple(mean.shape)}")
    std = std.clamp_min(torch.finfo(torch.float64).tiny ** 0.25)
    nlpd = 0.5 * math.log(2 * math.pi) + std.log() + 0.5 * (err / std) ** 2
    at = tuple(int((err <= z * std).sum()) for z in _Z_NOMINAL)
    return PredictionScore(err.numel(), float(err.sum()), float(nlpd.sum()), int((err <= Z95 * std).sum()), at)


def aggregate_predictions(scores: Sequence[PredictionScore]) -> PredictionScore:
    """Pool element sums of many instances (each element of each instance weighs the same)."""
    total = PredictionScore(0, 0.0, 0.0, 0)
    for s in scores:
        total = total + s
    return total
