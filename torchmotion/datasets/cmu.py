"""Adapters for ``cmu-mocap6``: CMU exercise routines with one label per 0.1 s, from the raw AMC files or the
compact subset shipped in ``torchmotion/datasets/assets`` (made by :mod:`torchmotion.datasets.make_cmu_subset`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from torchmotion.data import (
    CMU_ACTIONS,
    DataFormatError,
    MotionDataset,
    Recording,
    labels_to_segments,
    read_amc,
    read_cmu_labels,
)
from torchmotion.data.acclaim import read_skeleton_key
from torchmotion.data.errors import check_file
from torchmotion.datasets._paths import dataset_folder

__all__ = ["cmu_mocap6", "cmu_mocap6_10fps", "SUBSET_CHANNELS", "SUBSET_PATH", "FOLDER"]

FOLDER = "cmu-mocap6"
AMC_RATE = 120.0
FRAMES_PER_LABEL = 12  # one label per 0.1 s at 120 Hz
#: The channels kept in the shipped subset (and loaded by default from the raw files).
SUBSET_CHANNELS = (
    "lowerback_rx",
    "rfemur_rx", "lfemur_rx", "rtibia_rx", "ltibia_rx",
    "rhumerus_rx", "rhumerus_ry", "rhumerus_rz", "lhumerus_rx", "lhumerus_ry", "lhumerus_rz",
)
SUBSET_PATH = Path(__file__).with_name("assets") / "cmu_mocap6_subset.npz"


def _labelled(recording: Recording, labels: torch.Tensor, rate: float | None) -> Recording:
    recording.segments = labels_to_segments(labels, len(recording), FRAMES_PER_LABEL, CMU_ACTIONS, recording.source)
    return recording if rate is None else recording.resample(rate)


def cmu_mocap6(
    root: str | Path | None = None, channels: Sequence[str] | str | None = None, rate: float | None = 100.0
) -> MotionDataset:
    """The mocap6 routines (subjects 13 and 14, 12 exercises) with their block labels as segments.

    One :class:`~torchmotion.data.Segment` per run of equal labels, i.e. one exercise block of several
    repetitions (labels such as ``"squat"``, ``"jumping_jack"``, ``"toe_touch_two_hands"``, see
    :data:`~torchmotion.data.CMU_ACTIONS`), not single repetitions.

    Args:
        root: None loads the subset shipped inside the package (:data:`SUBSET_CHANNELS`, float32, 120 Hz before
            resampling; runs without ``../shared``); otherwise the shared data root holding ``cmu-mocap6/`` (or
            that folder), read from ``amc/*.amc`` and ``truelabels/*.txt``.
        channels: channel names ``<bone>_<dof>`` (default :data:`SUBSET_CHANNELS`); ``"all"`` for all 62 (raw
            files only).
        rate: resample to this rate (Hz); None keeps 120 Hz.

    Returns:
        Dataset ``"cmu_mocap6"``, subjects ``"13"`` and ``"14"``, trial = ``"13_29"`` etc.

    Shape:
        each recording ``values (T, D)``.
    """
    if root is None:
        return _shipped(channels, rate)
    folder = dataset_folder(root, FOLDER, "amc/*.amc")
    key = folder / "amc" / "SkeletonJoints.key"
    skeleton = read_skeleton_key(key) if key.exists() else None
    if channels == "all":
        channels = None
    elif channels is None:
        channels = SUBSET_CHANNELS
    recordings, unlabelled = [], []
    for path in sorted((folder / "amc").glob("*.amc")):
        labels_path = folder / "truelabels" / f"{path.stem}.txt"
        if not labels_path.exists():
            unlabelled.append(path.stem)
            continue
        recording = read_amc(path, skeleton=skeleton, columns=channels)
        recordings.append(_labelled(recording, read_cmu_labels(labels_path), rate))
    loaded = {r.trial for r in recordings}
    labels_only = sorted(p.stem for p in (folder / "truelabels").glob("*.txt") if p.stem not in loaded)
    meta = {"folder": str(folder), "labels_without_motion": labels_only, "motion_without_labels": unlabelled}
    return MotionDataset("cmu_mocap6", recordings, meta)


def _shipped(channels: Sequence[str] | str | None, rate: float | None) -> MotionDataset:
    with np.load(check_file(SUBSET_PATH), allow_pickle=False) as archive:
        names = tuple(str(c) for c in archive["channels"])
        trials = [str(t) for t in archive["trials"]]
        stored_rate = float(archive["rate"])
        recordings = []
        for trial in trials:
            values = torch.from_numpy(archive[f"values_{trial}"].astype(np.float32))
            recording = Recording(
                times=torch.arange(values.shape[0], dtype=torch.float64) / stored_rate,
                values=values,
                joint_names=names,
                rate=stored_rate,
                subject=trial.split("_")[0],
                trial=trial,
                source=f"{SUBSET_PATH}:{trial}",
            )
            if channels == "all":
                raise DataFormatError(f"{SUBSET_PATH}: the shipped subset holds only {', '.join(names)}; pass root= for all 62")
            if channels is not None:
                recording = recording.select(list(channels))
            recordings.append(_labelled(recording, torch.from_numpy(archive[f"labels_{trial}"].astype(np.int64)), rate))
    return MotionDataset("cmu_mocap6", recordings, {"folder": str(SUBSET_PATH.parent), "shipped_subset": True})


def cmu_mocap6_10fps(root: str | Path | None = None) -> MotionDataset:
    """``mocap6.mat``: all six routines (14_06 included) as 12 zero-mean channels block-averaged to 10 Hz.

    Channel names follow the AMC naming (``lowerback.rx`` -> ``lowerback_rx``); one label per frame. The upstream
    ``MakeDataset.m`` averages blocks of 12 AMC frames (block k = frames 12k..12k+11, the last block partial) and
    drops block 0 (for its autoregressive ``Xprev``), so frame t here is block t + 1 and its time is set to the
    block's start, ``(t + 1) / 10`` s; its label is ``truelabels`` entry t + 1.

    Args:
        root: the shared data root holding ``cmu-mocap6/`` (or that folder); None: the default root.

    Returns:
        Dataset ``"cmu_mocap6_10fps"`` at 10 Hz.
    """
    from scipy.io import loadmat  # scipy only for this adapter

    folder = dataset_folder(root, FOLDER, "mocap6.mat")
    path = folder / "mocap6.mat"
    try:
        mat = loadmat(path, squeeze_me=True, struct_as_record=False)
        sequences, channel_list = mat["DataBySeq"], mat["ChannelNames"]
    except (KeyError, ValueError, NotImplementedError) as error:
        raise DataFormatError(f"{path}: not a mocap6 MATLAB file with DataBySeq/ChannelNames ({error})") from None
    names = tuple(str(c).replace(".", "_") for c in channel_list)
    recordings = []
    for seq in np.atleast_1d(sequences):
        X = np.asarray(seq.X, dtype=np.float64)
        labels = torch.as_tensor(np.atleast_1d(seq.TrueZ).astype(np.int64))
        trial = str(seq.filename)
        recording = Recording(
            times=(torch.arange(X.shape[0], dtype=torch.float64) + 1) / 10.0,
            values=torch.from_numpy(X).float(),
            joint_names=names,
            rate=10.0,
            subject=trial.split("_")[0],
            trial=trial,
            source=f"{path}:{trial}",
        )
        recording.segments = labels_to_segments(labels, X.shape[0], 1, CMU_ACTIONS, recording.source)
        recordings.append(recording)
    return MotionDataset("cmu_mocap6_10fps", recordings, {"folder": str(folder)})

