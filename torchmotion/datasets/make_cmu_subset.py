"""Convert the mocap6 AMC routines into the compact subset shipped in ``torchmotion/datasets/assets``.

Keeps :data:`torchmotion.datasets.cmu.SUBSET_CHANNELS` (11 joint angles: lower back, femurs, tibias, humeri) at the
original 120 Hz as float32, with the 0.1 s block labels, in one compressed ``.npz`` (no pickles).
:func:`torchmotion.datasets.cmu_mocap6` with ``root=None`` reads it.

Run from the repository root (needs ``../shared/data/cmu-mocap6``)::

    python -m torchmotion.datasets.make_cmu_subset [--root ../shared/data] [--out torchmotion/datasets/assets/cmu_mocap6_subset.npz]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from torchmotion.data import read_amc, read_cmu_labels
from torchmotion._atomic import atomic_open
from torchmotion.data.acclaim import read_skeleton_key
from torchmotion.datasets._paths import dataset_folder
from torchmotion.datasets.cmu import AMC_RATE, FOLDER, SUBSET_CHANNELS, SUBSET_PATH

#: The upstream commit the shared files come from (see ../shared/data/README.md).
SOURCE = "github.com/michaelchughes/mocap6dataset@0fbfc4d2e13c55e30970aaebc73c90092679f4e1 (CMU mocap subjects 13, 14)"


def convert(root: str | Path | None, out: str | Path = SUBSET_PATH) -> Path:
    """Write the subset archive atomically; returns its path."""
    folder = dataset_folder(root, FOLDER, "amc/*.amc")
    skeleton = read_skeleton_key(folder / "amc" / "SkeletonJoints.key")
    arrays: dict[str, np.ndarray] = {}
    trials = []
    for path in sorted((folder / "amc").glob("*.amc")):
        labels_path = folder / "truelabels" / f"{path.stem}.txt"
        if not labels_path.exists():
            continue
        recording = read_amc(path, skeleton=skeleton, columns=SUBSET_CHANNELS, rate=AMC_RATE)
        arrays[f"values_{path.stem}"] = recording.values.numpy().astype(np.float32)
        arrays[f"labels_{path.stem}"] = read_cmu_labels(labels_path).numpy().astype(np.int16)
        trials.append(path.stem)
    arrays.update(
        channels=np.array(SUBSET_CHANNELS), trials=np.array(trials), rate=np.array(AMC_RATE), source=np.array(SOURCE)
    )
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(out, "wb") as handle:
        np.savez_compressed(handle, **arrays)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", default=None, help="shared data root holding cmu-mocap6/ (default: $TORCHMOTION_DATA or ../shared/data)")
    parser.add_argument("--out", default=str(SUBSET_PATH), help="archive to write")
    args = parser.parse_args(argv)
    from torchmotion._cli import check_output_file
    from torchmotion.cli import CLIError

    try:
        check_output_file(args.out)  # before the conversion, not after it
    except CLIError as error:
        parser.error(str(error))
    path = convert(args.root, args.out)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
