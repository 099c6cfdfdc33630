"""The datasets torchmotion knows: name -> loader, where its files are expected, whether they are there."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torchmotion.data import DataFileNotFoundError, MotionDataset, UnknownDatasetError
from torchmotion.datasets import cmu, opencap, synthetic
from torchmotion.datasets._paths import dataset_folder, default_root

__all__ = ["DatasetInfo", "registry", "load", "info"]


@dataclass(frozen=True)
class DatasetInfo:
    """One known dataset.

    Attributes:
        name: registry name (``load(name)``).
        description: one line.
        loader: ``loader(root, **options) -> MotionDataset``.
        folder: sub-folder of the data root holding its files; None for data that lives in the package.
        marker: glob inside ``folder`` that must match for the files to count as present.
        embedded: loads without any external file.
    """

    name: str
    description: str
    loader: Callable[..., MotionDataset]
    folder: str | None = None
    marker: str = "*"
    embedded: bool = False
    count: Callable[[Path | None], tuple[int | None, int | None]] | None = None

    def expected(self, root: str | Path | None = None) -> str:
        """Where the files are expected (or ``"embedded"``)."""
        if self.folder is None:
            return "embedded (generated)" if self.name == "paper_like" else "embedded"
        return str((default_root() if root is None else Path(root)) / self.folder)

    def location(self, root: str | Path | None = None) -> Path | None:
        if self.folder is None:
            return None
        try:
            return dataset_folder(root, self.folder, self.marker)
        except DataFileNotFoundError:
            return None

    def present(self, root: str | Path | None = None) -> bool:
        return self.embedded or self.location(root) is not None

    def summary(self, root: str | Path | None = None) -> dict[str, Any]:
        """Name, description, where expected, present, and (where cheap) recordings and labelled demonstrations."""
        present = self.present(root)
        recordings = demonstrations = None
        if present and self.count is not None:
            recordings, demonstrations = self.count(self.location(root))
        return {
            "name": self.name,
            "description": self.description,
            "expected": self.expected(root),
            "present": present,
            "recordings": recordings,
            "demonstrations": demonstrations,
        }


def _count_paper_like(_: Path | None) -> tuple[int, int]:
    m = synthetic
    trials = sum(m.SQUAT_TRIALS) + sum(m.STOOP_TRIALS)
    lifts = sum(m.LIFT_KNEE) + sum(m.LIFT_SHOULDER)
    return trials + lifts, 2 * trials + lifts


def _count_opencap(folder: Path | None) -> tuple[int, int]:
    return len(list(folder.glob("*.mot"))), 0  # repetitions are not labelled


def _count_cmu_shipped(_: Path | None) -> tuple[int, int]:
    import numpy as np

    with np.load(cmu.SUBSET_PATH, allow_pickle=False) as archive:
        blocks = [archive[f"labels_{t}"] for t in archive["trials"]]
    return len(blocks), sum(int((np.diff(b) != 0).sum()) + 1 for b in blocks)


def _count_cmu_full(folder: Path | None) -> tuple[int, int]:
    from torchmotion.data import read_cmu_labels

    stems = [p.stem for p in (folder / "amc").glob("*.amc") if (folder / "truelabels" / f"{p.stem}.txt").exists()]
    labels = [read_cmu_labels(folder / "truelabels" / f"{stem}.txt") for stem in stems]
    # runs of equal labels in the files (a final one-block run past the last frame would count; none in mocap6)
    return len(stems), sum(int((z[1:] != z[:-1]).sum()) + 1 for z in labels)


def _count_cmu_10fps(folder: Path | None) -> tuple[int, int]:
    import numpy as np
    from scipy.io import loadmat

    sequences = loadmat(folder / "mocap6.mat", squeeze_me=True, struct_as_record=False)["DataBySeq"]
    labels = [np.atleast_1d(s.TrueZ) for s in np.atleast_1d(sequences)]
    return len(labels), sum(int((np.diff(z) != 0).sum()) + 1 for z in labels)


_REGISTRY = {
    info.name: info
    for info in [
        DatasetInfo(
            "paper_like",
            "synthetic squat/stoop/lift trials like the study's: 8 subjects, 100 Hz, arm_flex_r + hip_flexion_r",
            lambda root, **options: synthetic.paper_like(**options),
            embedded=True,
            count=_count_paper_like,
        ),
        DatasetInfo(
            "cmu_mocap6",
            "CMU exercise routines, 11 joint angles, 0.1 s block labels, resampled to 100 Hz (shipped subset)",
            lambda root, **options: cmu.cmu_mocap6(root, **options),
            embedded=True,
            count=_count_cmu_shipped,
        ),
        DatasetInfo(
            "opencap_expert1",
            "OpenSim IK of one subject (squats, sit-to-stand, drop jumps, walking), 100 Hz, unsegmented",
            lambda root, **options: opencap.opencap_expert1(root, **options),
            folder=opencap.FOLDER,
            marker="*.mot",
            count=_count_opencap,
        ),
        DatasetInfo(
            "cmu_mocap6_full",
            "CMU exercise routines from the raw AMC files (62 channels available), block labels, 100 Hz",
            lambda root, **options: cmu.cmu_mocap6(default_root() if root is None else root, **options),
            folder=cmu.FOLDER,
            marker="amc/*.amc",
            count=_count_cmu_full,
        ),
        DatasetInfo(
            "cmu_mocap6_10fps",
            "mocap6.mat: the six routines (14_06 included), 12 zero-mean channels at 10 Hz, labels per frame",
            lambda root, **options: cmu.cmu_mocap6_10fps(root, **options),
            folder=cmu.FOLDER,
            marker="mocap6.mat",
            count=_count_cmu_10fps,
        ),
    ]
}


def registry() -> dict[str, DatasetInfo]:
    """Every known dataset by name (a copy: changing it changes nothing)."""
    return dict(_REGISTRY)


def _lookup(name: str) -> DatasetInfo:
    key = name.strip().lower().replace("-", "_")
    if key not in _REGISTRY:
        raise UnknownDatasetError(f"unknown dataset {name!r}; known datasets: {', '.join(_REGISTRY)}")
    return _REGISTRY[key]


def load(name: str, root: str | Path | None = None, **options: Any) -> MotionDataset:
    """Load a dataset by registry name (``-`` and ``_`` are interchangeable, case is ignored).

    Args:
        name: e.g. ``"paper_like"``, ``"opencap_expert1"``, ``"cmu_mocap6"``.
        root: data root for datasets with files (default ``$TORCHMOTION_DATA`` or ``../shared/data``); for
            ``cmu_mocap6`` None means the shipped subset.
        **options: passed to the dataset's function (e.g. ``seed``, ``joints`` for ``paper_like``; ``columns`` for
            ``opencap_expert1``; ``channels``, ``rate`` for ``cmu_mocap6``).

    Raises:
        UnknownDatasetError: the name is not in :func:`registry` (the message lists the known names).
        DataFileNotFoundError: the dataset's files are not where expected.
    """
    return _lookup(name).loader(root, **options)


def info(name: str | None = None, root: str | Path | None = None) -> list[dict[str, Any]]:
    """:meth:`DatasetInfo.summary` of one dataset or of all."""
    infos = [_lookup(name)] if name is not None else list(_REGISTRY.values())
    return [i.summary(root) for i in infos]
