"""A motion dataset: recordings plus their segmented demonstrations, grouped by label and subject."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from torchmotion.data.errors import DataFormatError
from torchmotion.data.recording import Demonstration, Recording

__all__ = ["MotionDataset", "Fold"]


@dataclass(eq=False)
class MotionDataset:
    """A named collection of recordings that share joint names and sampling rate.

    Attributes:
        name: dataset name (as in :func:`torchmotion.datasets.registry`).
        recordings: the raw recordings, each with its labelled segments.
        meta: free ground-truth information of the generator or adapter (e.g. nominal durations per label).

    Example:
        >>> from torchmotion.datasets import paper_like
        >>> data = paper_like(seed=0)
        >>> data.labels
        ['lift_knee', 'lift_shoulder', 'squat', 'stoop']
        >>> fold = next(data.leave_one_subject_out())
        >>> fold.held_out in fold.train.subjects
        False
    """

    name: str
    recordings: list[Recording]
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.recordings = list(self.recordings)
        if self.recordings:
            first = self.recordings[0]
            for r in self.recordings[1:]:
                if r.joint_names != first.joint_names:
                    raise DataFormatError(
                        f"dataset {self.name!r}: recording {r.subject}/{r.trial} has joints {r.joint_names}, "
                        f"{first.subject}/{first.trial} has {first.joint_names}; select common joints first"
                    )
                if abs(r.rate - first.rate) > 1e-6 * first.rate:
                    raise DataFormatError(
                        f"dataset {self.name!r}: recording {r.subject}/{r.trial} is at {r.rate} Hz, "
                        f"{first.subject}/{first.trial} at {first.rate} Hz; resample first"
                    )

    def __len__(self) -> int:
        return len(self.recordings)

    def __repr__(self) -> str:
        return (
            f"MotionDataset({self.name!r}, {len(self.recordings)} recordings, "
            f"{sum(len(r.segments) for r in self.recordings)} demonstrations, subjects={self.subjects}, "
            f"joints={self.joint_names}, rate={self.rate})"
        )

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.recordings[0].joint_names if self.recordings else ()

    @property
    def rate(self) -> float | None:
        return self.recordings[0].rate if self.recordings else None

    @property
    def subjects(self) -> list[str]:
        """Subjects in order of first appearance."""
        return list(dict.fromkeys(r.subject for r in self.recordings))

    @property
    def labels(self) -> list[str]:
        """Sorted labels of all segments."""
        return sorted({s.label for r in self.recordings for s in r.segments})

    def recordings_of(self, subject: str) -> list[Recording]:
        return [r for r in self.recordings if r.subject == subject]

    def demonstrations(
        self, label: str | None = None, subject: str | None = None, exclude_subject: str | None = None
    ) -> list[Demonstration]:
        """All segmented demonstrations, optionally filtered, in recording order."""
        out = []
        for r in self.recordings:
            if (subject is not None and r.subject != subject) or (exclude_subject is not None and r.subject == exclude_subject):
                continue
            for k, s in enumerate(r.segments):
                if label is None or s.label == label:
                    out.append(r.demonstration(k))
        return out

    def by_label(self, subjects: Sequence[str] | None = None) -> dict[str, list[Demonstration]]:
        """Demonstrations grouped by label (sorted), from ``subjects`` only if given."""
        keep = None if subjects is None else set(subjects)
        groups: dict[str, list[Demonstration]] = {label: [] for label in self.labels}
        for r in self.recordings:
            if keep is not None and r.subject not in keep:
                continue
            for k, s in enumerate(r.segments):
                groups[s.label].append(r.demonstration(k))
        return {label: demos for label, demos in groups.items() if demos}

    def counts(self) -> dict[str, int]:
        """Number of demonstrations per label."""
        return {label: len(demos) for label, demos in self.by_label().items()}

    def subset(self, subjects: Sequence[str], name: str | None = None) -> MotionDataset:
        """The recordings of ``subjects`` only."""
        keep = set(subjects)
        return MotionDataset(name or self.name, [r for r in self.recordings if r.subject in keep], dict(self.meta))

    def select(self, joint_names: str | Sequence[str]) -> MotionDataset:
        """Every recording restricted to ``joint_names``."""
        return MotionDataset(self.name, [r.select(joint_names) for r in self.recordings], dict(self.meta))

    def resample(self, rate: float) -> MotionDataset:
        """Every recording resampled to ``rate`` Hz."""
        return MotionDataset(self.name, [r.resample(rate) for r in self.recordings], dict(self.meta))

    def leave_one_subject_out(self) -> Iterator[Fold]:
        """One :class:`Fold` per subject: train on all the others, test on that one (the paper's protocol)."""
        subjects = self.subjects
        for held_out in subjects:
            others = [s for s in subjects if s != held_out]
            yield Fold(held_out, self.subset(others), self.subset([held_out]))


@dataclass
class Fold:
    """One inter-subject cross-validation split."""

    held_out: str
    train: MotionDataset
    test: MotionDataset
