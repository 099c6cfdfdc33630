"""Acclaim ``.amc`` motion files (CMU motion capture) and the CMU block-label files of mocap6.

An AMC file: header lines starting with ``#`` or ``:`` (``:FULLY-SPECIFIED``, ``:DEGREES``), then per frame a
line with the frame number followed by one line per bone, ``bone v1 v2 ...``, with one value per degree of
freedom of that bone in the skeleton's order. Channel names are ``<bone>_<dof>`` (e.g. ``rfemur_rx``), the
bone/dof order comes from a ``SkeletonJoints.key`` style file (one line per bone: ``bone dof dof ...``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from torchmotion.data.errors import DataFormatError, check_ascii_numbers, check_file, warn_if_truncated, where
from torchmotion.data.recording import Recording, Segment

__all__ = [
    "CMU_ACTIONS",
    "CMU_SKELETON",
    "channel_names",
    "labels_to_segments",
    "read_amc",
    "read_cmu_labels",
    "read_skeleton_key",
]

#: Bones and their degrees of freedom of the CMU skeleton, in the order of mocap6's ``SkeletonJoints.key``.
CMU_SKELETON: tuple[tuple[str, tuple[str, ...]], ...] = tuple(
    (bone, tuple(dofs.split()))
    for bone, dofs in [
        ("root", "tx ty tz rx ry rz"), ("lowerback", "rx ry rz"), ("upperback", "rx ry rz"),
        ("thorax", "rx ry rz"), ("lowerneck", "rx ry rz"), ("upperneck", "rx ry rz"), ("head", "rx ry rz"),
        ("rclavicle", "ry rz"), ("rhumerus", "rx ry rz"), ("rradius", "rx"), ("rwrist", "ry"),
        ("rhand", "rx rz"), ("rfingers", "rx"), ("rthumb", "rx rz"), ("lclavicle", "ry rz"),
        ("lhumerus", "rx ry rz"), ("lradius", "rx"), ("lwrist", "ry"), ("lhand", "rx rz"), ("lfingers", "rx"),
        ("lthumb", "rx rz"), ("rfemur", "rx ry rz"), ("rtibia", "rx"), ("rfoot", "rx rz"), ("rtoes", "rx"),
        ("lfemur", "rx ry rz"), ("ltibia", "rx"), ("lfoot", "rx rz"), ("ltoes", "rx"),
    ]
)

#: mocap6 action classes; label k in a truelabels file is ``CMU_ACTIONS[k - 1]``.
CMU_ACTIONS: tuple[str, ...] = (
    "jumping_jack", "jog", "squat", "knee_raise", "arm_circle", "twist", "side_reach", "box", "up_down",
    "toe_touch_one_hand", "side_bend", "toe_touch_two_hands",
)

Skeleton = Sequence[tuple[str, Sequence[str]]]


def read_skeleton_key(path: str | Path) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """Read a ``SkeletonJoints.key`` file: one line per bone, ``bone dof dof ...``."""
    path = check_file(path)
    skeleton = []
    for number, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        tokens = line.split()
        if not tokens:
            continue
        if len(tokens) < 2:
            raise DataFormatError(f"{where(path, number)}: expected 'bone dof [dof ...]', found {line!r}")
        skeleton.append((tokens[0], tuple(tokens[1:])))
    if not skeleton:
        raise DataFormatError(f"{path}: empty skeleton key")
    return tuple(skeleton)


def channel_names(skeleton: Skeleton = CMU_SKELETON) -> tuple[str, ...]:
    """``<bone>_<dof>`` for every channel, in skeleton order, e.g. ``('root_tx', ..., 'ltoes_rx')``."""
    return tuple(f"{bone}_{dof}" for bone, dofs in skeleton for dof in dofs)


def read_amc(
    path: str | Path,
    skeleton: Skeleton | str | Path | None = None,
    columns: Sequence[str] | None = None,
    *,
    rate: float = 120.0,
    subject: str | None = None,
    trial: str | None = None,
    dtype: torch.dtype = torch.float32,
) -> Recording:
    """Read an Acclaim ``.amc`` file as a :class:`Recording` with channels ``<bone>_<dof>``.

    Args:
        path: the file.
        skeleton: bone/dof order: a key file path, a sequence of ``(bone, dofs)``, or None for a
            ``SkeletonJoints.key`` next to the file if there is one, else :data:`CMU_SKELETON`.
        columns: channel names to keep (default all), e.g. ``["rfemur_rx", "rtibia_rx"]``.
        rate: frame rate, Hz (CMU: 120).
        subject: subject id (default: the part of the stem before ``_``, e.g. ``"13"`` for ``13_29.amc``).
        trial: trial id (default: the file stem).
        dtype: dtype of the values.

    Returns:
        The recording, angles in degrees (``:RADIANS`` files are converted), translations as stored.

    Raises:
        DataFileNotFoundError / DataFormatError naming file, line and channel for: an unknown bone, a bone with
        the wrong number of values, a non-numeric value, a frame missing a bone, frame numbers that do not
        count up by one, a file without frames, a missing requested column, a number written with non-ASCII
        characters (``'١٢'``, ``'²'``).

    Warns:
        TruncatedFileWarning: the file does not end with a line end (cut inside its last number?). A file cut
        anywhere else fails the last frame's field or bone count.

    Shape:
        ``values (T, D)`` with T frames and D channels.
    """
    path = check_file(path)
    if skeleton is None:
        key = path.with_name("SkeletonJoints.key")
        skeleton = read_skeleton_key(key) if key.exists() else CMU_SKELETON
    elif isinstance(skeleton, (str, Path)):
        skeleton = read_skeleton_key(skeleton)
    names = channel_names(skeleton)
    offsets, position = {}, 0
    for bone, dofs in skeleton:
        offsets[bone] = (position, len(dofs))
        position += len(dofs)
    n_bones = len(offsets)

    raw_text = path.read_text(encoding="utf-8", errors="replace")
    lines = raw_text.splitlines()
    in_radians = False
    frames: list[np.ndarray] = []
    current: np.ndarray | None = None
    seen: set[str] = set()
    frame_line = 0

    def close_frame() -> None:
        if current is not None and len(seen) != n_bones:
            missing = [b for b in offsets if b not in seen]
            raise DataFormatError(
                f"{where(path, frame_line)}: frame {len(frames)} lacks bones {missing} (expected all of the skeleton)"
            )

    for number, line in enumerate(lines, start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        if text.startswith(":"):
            in_radians = in_radians or text.upper().startswith(":RADIANS")
            continue
        if not text.isascii():
            tokens = text.split()
            bone_columns = None
            if tokens[0] in offsets:
                start, count = offsets[tokens[0]]
                bone_columns = [None, *names[start : start + count]]
            check_ascii_numbers(text, path, number, bone_columns)
        if text.isdigit():
            close_frame()
            if int(text) != len(frames) + 1:
                raise DataFormatError(
                    f"{where(path, number)}: frame number {text} where frame {len(frames) + 1} was expected"
                )
            current = np.empty(position)
            frames.append(current)
            seen = set()
            frame_line = number
            continue
        tokens = text.split()
        bone = tokens[0]
        if current is None:
            raise DataFormatError(f"{where(path, number)}: bone line {bone!r} before the first frame number")
        if bone not in offsets:
            raise DataFormatError(f"{where(path, number)}: unknown bone {bone!r}; skeleton bones: {', '.join(offsets)}")
        start, count = offsets[bone]
        if len(tokens) - 1 != count:
            raise DataFormatError(
                f"{where(path, number)}: bone {bone!r} needs {count} values ({' '.join(dict(skeleton)[bone])}), "
                f"found {len(tokens) - 1}"
            )
        try:
            current[start : start + count] = [float(t) for t in tokens[1:]]
        except ValueError:
            for k, t in enumerate(tokens[1:]):
                try:
                    float(t)
                except ValueError:
                    raise DataFormatError(
                        f"{where(path, number, names[start + k])}: expected a number, found {t!r}"
                    ) from None
        if bone in seen:
            raise DataFormatError(f"{where(path, number)}: bone {bone!r} appears twice in frame {len(frames)}")
        seen.add(bone)
    close_frame()
    if not frames:
        raise DataFormatError(f"{path}: no frames (expected frame-number lines followed by bone lines)")
    warn_if_truncated(path, raw_text, len(lines))
    table = np.stack(frames)
    bad = ~np.isfinite(table)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise DataFormatError(f"{where(path, column=names[c])}: non-finite value in frame {r + 1}")
    if in_radians:
        rotational = [not n.split("_")[-1].startswith("t") for n in names]
        table[:, rotational] = np.degrees(table[:, rotational])
    stem = path.stem
    recording = Recording(
        times=torch.arange(len(frames), dtype=torch.float64) / rate,
        values=torch.from_numpy(table).to(dtype),
        joint_names=names,
        rate=rate,
        subject=stem.split("_")[0] if subject is None else subject,
        trial=stem if trial is None else trial,
        source=str(path),
    )
    return recording if columns is None else recording.select(list(columns))


def read_cmu_labels(path: str | Path) -> torch.Tensor:
    """Read a mocap6 ``truelabels`` file: whitespace-separated integer class ids, one per 0.1 s block.

    Returns:
        The labels (class ids start at 1, see :data:`CMU_ACTIONS`).

    Shape:
        ``(n_blocks,)`` int64.
    """
    path = check_file(path)
    labels = []
    text = path.read_text(encoding="utf-8", errors="replace")
    lines = text.splitlines()
    for number, line in enumerate(lines, start=1):
        for k, token in enumerate(line.split(), start=1):
            # ASCII digits only: '²'.isdigit() is True but int('²') fails, and int('١٢') is 12
            if not (token.isascii() and token.isdigit()) or not 1 <= int(token) <= len(CMU_ACTIONS):
                raise DataFormatError(f"{where(path, number)}: label {k} is {token!r}, expected a class id "
                                      f"1..{len(CMU_ACTIONS)} in ASCII digits")
            labels.append(int(token))
    if not labels:
        raise DataFormatError(f"{path}: no labels")
    warn_if_truncated(path, text, len(lines))
    return torch.tensor(labels, dtype=torch.int64)


def labels_to_segments(
    labels: torch.Tensor,
    n_frames: int,
    frames_per_block: int = 12,
    names: Sequence[str] = CMU_ACTIONS,
    source: str | None = None,
) -> list[Segment]:
    """Turn one label per block of frames into one :class:`Segment` per run of equal labels.

    The labels must cover the frames: ``ceil(n_frames / frames_per_block)`` blocks, or one more (mocap6's
    ``14_20`` has one label past its last frame; that block holds no frame and is dropped).

    Args:
        labels: class ids starting at 1.
        n_frames: frames of the recording.
        frames_per_block: 12 for 0.1 s at 120 Hz.
        names: label names, ``names[k - 1]`` for id k.
        source: for error messages.

    Returns:
        Segments in frame indices; the last one ends at ``n_frames``.

    Shape:
        ``labels (n_blocks,)``.
    """
    n_blocks = -(-n_frames // frames_per_block)
    if not n_blocks <= labels.shape[0] <= n_blocks + 1:
        raise DataFormatError(
            f"{where(source)}: {labels.shape[0]} block labels for {n_frames} frames "
            f"({n_blocks} blocks of {frames_per_block}); expected {n_blocks} (or {n_blocks + 1})"
        )
    labels = labels[:n_blocks].tolist()
    segments, begin = [], 0
    for k in range(1, n_blocks + 1):
        if k == n_blocks or labels[k] != labels[begin]:
            end = min(k * frames_per_block, n_frames)
            segments.append(Segment(begin * frames_per_block, end, names[labels[begin] - 1]))
            begin = k
    return segments
