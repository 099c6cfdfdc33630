"""Recordings (raw multi-demonstration trials), their labelled segments, and cut-out demonstrations."""

from __future__ import annotations

import dataclasses
import operator
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

from torchmotion.data.errors import DataFormatError, where
from torchmotion.data.resample import interpolate_linear, map_segment_indices, uniform_times

__all__ = ["Segment", "Recording", "Demonstration"]


@dataclass(frozen=True)
class Segment:
    """One labelled demonstration inside a recording (ground truth or a segmentation result).

    Attributes:
        start: first sample index (inclusive).
        end: one past the last sample (exclusive), Python slice convention.
        label: motion label, e.g. ``"squat"``, ``"stoop"``, ``"lift_knee"``, ``"lift_shoulder"``.
        tag: free extra ground truth, e.g. ``"pick_up"`` / ``"put_down"`` in :func:`paper_like`.
        speed: true phase speed ``v = T_nom / duration`` where the data set knows it (synthetic data), else None.
    """

    start: int
    end: int
    label: str
    tag: str = ""
    speed: float | None = None

    def __post_init__(self) -> None:
        try:  # accept numpy / 0-d tensor integers, store plain ints
            object.__setattr__(self, "start", operator.index(self.start))
            object.__setattr__(self, "end", operator.index(self.end))
        except TypeError:
            raise TypeError(f"Segment start/end must be integers, got {self.start!r}, {self.end!r}") from None
        if not 0 <= self.start < self.end:
            raise ValueError(f"Segment needs 0 <= start < end, got start={self.start}, end={self.end}")

    def __len__(self) -> int:
        return self.end - self.start


@dataclass(eq=False)  # tensors inside: equality is identity
class Demonstration:
    """One cut-out motion: the samples of a :class:`Segment`, times restarting at 0.

    Shape:
        ``values (T, D)``, ``times (T,)``, ``phase (T,)`` (or None).
    """

    values: torch.Tensor
    times: torch.Tensor
    label: str
    subject: str
    trial: str
    rate: float
    joint_names: tuple[str, ...]
    phase: torch.Tensor | None = None
    start: int = 0
    speed: float | None = None
    tag: str = ""

    @property
    def duration(self) -> float:
        """Seconds from the first to the last sample, ``(T - 1) / rate``."""
        return (self.values.shape[0] - 1) / self.rate

    def __len__(self) -> int:
        return self.values.shape[0]


@dataclass(eq=False)  # tensors inside: equality is identity
class Recording:
    """A raw recording: joint angles over time, with labelled segments and, for synthetic data, the true phase.

    Attributes:
        times: seconds, strictly increasing, float64.
        values: joint angles in degrees.
        joint_names: one name per column of ``values`` (OpenSim coordinate names or ``bone_dof`` for AMC).
        rate: sampling rate, Hz.
        subject, trial: identifiers.
        segments: labelled demonstrations (may be empty: unsegmented raw data).
        phase: true phase in [0, 1] inside segments, NaN outside (synthetic data only).
        source: the file it came from, for error messages.
        meta: free extra information (e.g. ``box_held_at_start`` in :func:`torchmotion.datasets.paper_like`).

    Shape:
        ``times (T,)``, ``values (T, D)``, ``phase (T,)``.
    """

    times: torch.Tensor
    values: torch.Tensor
    joint_names: tuple[str, ...]
    rate: float
    subject: str = ""
    trial: str = ""
    segments: list[Segment] = field(default_factory=list)
    phase: torch.Tensor | None = None
    source: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.joint_names = tuple(self.joint_names)
        self.segments = list(self.segments)
        at = where(self.source)
        if not isinstance(self.times, torch.Tensor) or self.times.ndim != 1:
            raise DataFormatError(f"{at}: times must be a 1-D tensor, got {getattr(self.times, 'shape', type(self.times))}")
        self.times = self.times.to(torch.float64)
        if not isinstance(self.values, torch.Tensor) or self.values.ndim != 2:
            raise DataFormatError(f"{at}: values must be a (T, D) tensor, got {getattr(self.values, 'shape', type(self.values))}")
        T, D = self.values.shape
        if self.times.shape[0] != T or T == 0:
            raise DataFormatError(f"{at}: {self.times.shape[0]} times for {T} rows of values (need equal, > 0)")
        if len(self.joint_names) != D:
            raise DataFormatError(f"{at}: {len(self.joint_names)} joint names {self.joint_names} for {D} columns")
        if len(set(self.joint_names)) != D:
            raise DataFormatError(f"{at}: duplicate joint names in {self.joint_names}")
        steps = torch.diff(self.times)
        if T > 1 and not bool((steps > 0).all()):
            bad = int(torch.nonzero(~(steps > 0))[0]) + 1
            raise DataFormatError(
                f"{at}: times must increase strictly; sample {bad} has t={float(self.times[bad])} after "
                f"t={float(self.times[bad - 1])}"
            )
        finite = torch.isfinite(self.values)
        if not bool(finite.all()):
            row, col = (int(i) for i in torch.nonzero(~finite)[0])
            raise DataFormatError(f"{where(self.source, column=self.joint_names[col])}: non-finite value at sample {row}")
        if not self.rate > 0:
            raise DataFormatError(f"{at}: rate must be > 0 Hz, got {self.rate}")
        self.rate = float(self.rate)
        for segment in self.segments:
            if segment.end > T:
                raise DataFormatError(f"{at}: segment {segment} ends past the {T} samples of the recording")
        if self.phase is not None and tuple(self.phase.shape) != (T,):
            raise DataFormatError(f"{at}: phase must have shape ({T},), got {tuple(self.phase.shape)}")

    def __len__(self) -> int:
        return self.values.shape[0]

    @property
    def duration(self) -> float:
        """Seconds from the first to the last sample."""
        return float(self.times[-1] - self.times[0])

    def column_indices(self, joint_names: str | Sequence[str]) -> list[int]:
        """Indices of the named columns; a :class:`DataFormatError` lists the names present if one is missing."""
        names = [joint_names] if isinstance(joint_names, str) else list(joint_names)
        missing = [n for n in names if n not in self.joint_names]
        if missing:
            raise DataFormatError(
                f"{where(self.source)}: no column {', '.join(repr(m) for m in missing)}; "
                f"columns present: {', '.join(self.joint_names)}"
            )
        return [self.joint_names.index(n) for n in names]

    def select(self, joint_names: str | Sequence[str]) -> Recording:
        """The same recording restricted to (and reordered as) ``joint_names``."""
        index = self.column_indices(joint_names)
        names = tuple(self.joint_names[i] for i in index)
        return dataclasses.replace(self, values=self.values[:, index].clone(), joint_names=names)

    def resample(self, rate: float) -> Recording:
        """Resample to a uniform ``rate`` (Hz) starting at ``times[0]``.

        Values are linearly interpolated; each segment keeps the new samples within its old time span; the true
        phase is linearly interpolated inside the segments and NaN outside.
        """
        new_times = uniform_times(float(self.times[0]), float(self.times[-1]), rate)
        values = interpolate_linear(self.times, self.values, new_times)
        n = new_times.shape[0]
        segments = []
        for s in self.segments:
            start, end = map_segment_indices(self.times, s.start, s.end, float(self.times[0]), rate, n)
            segments.append(dataclasses.replace(s, start=start, end=end))
        phase = None
        if self.phase is not None:
            # NaN outside segments would leak into neighbours with weight 0 (NaN * 0 = NaN): fill, then re-mask.
            filled = interpolate_linear(self.times, torch.nan_to_num(self.phase, nan=0.0), new_times)
            phase = torch.full_like(filled, float("nan"))
            for s in segments:
                phase[s.start : s.end] = filled[s.start : s.end]
        return dataclasses.replace(
            self, times=new_times, values=values, rate=float(rate), segments=segments, phase=phase
        )

    def demonstration(self, k: int) -> Demonstration:
        """The ``k``-th segment cut out as a :class:`Demonstration` (times restart at 0)."""
        if not -len(self.segments) <= k < len(self.segments):
            raise IndexError(f"{where(self.source)}: recording has {len(self.segments)} segments, asked for {k}")
        s = self.segments[k]
        return Demonstration(
            values=self.values[s.start : s.end],
            times=self.times[s.start : s.end] - self.times[s.start],
            label=s.label,
            subject=self.subject,
            trial=self.trial,
            rate=self.rate,
            joint_names=self.joint_names,
            phase=None if self.phase is None else self.phase[s.start : s.end],
            start=s.start,
            speed=s.speed,
            tag=s.tag,
        )

    def demonstrations(self) -> list[Demonstration]:
        """Every segment cut out, in order."""
        return [self.demonstration(k) for k in range(len(self.segments))]
