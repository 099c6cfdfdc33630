"""Adapter for ``opencap-expert1``: OpenSim IK joint angles of one subject, 100 Hz, one trial per ``.mot`` file."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from torchmotion.data import MotionDataset, read_mot
from torchmotion.datasets._paths import dataset_folder

__all__ = ["opencap_expert1", "opencap_label", "FOLDER"]

FOLDER = "opencap-expert1"
_MOTIONS = {"squats": "squat", "STS": "sit_to_stand", "DJ": "drop_jump", "walking": "walking"}
_VARIANTS = {"": "", "Asym": "asymmetric", "Fast": "fast", "weakLegs": "weak_legs", "TI": "toe_in", "TO": "toe_out", "TS": "trunk_sway"}


def opencap_label(stem: str) -> tuple[str, str]:
    """Motion label and variant from a file stem: ``"squatsAsym1"`` -> ``("squat", "asymmetric")``.

    Unknown motions keep their letters, lower-cased (``"hop2"`` -> ``("hop", "")``).
    """
    letters = stem.rstrip("0123456789")
    for motion in sorted(_MOTIONS, key=len, reverse=True):
        if letters.startswith(motion):
            rest = letters[len(motion) :]
            return _MOTIONS[motion], _VARIANTS.get(rest, rest.lower())
    return letters.lower(), ""


def opencap_expert1(root: str | Path | None = None, columns: Sequence[str] | None = None) -> MotionDataset:
    """Every ``.mot`` file of ``opencap-expert1`` as one unsegmented :class:`~torchmotion.data.Recording`.

    The file name is the only label (repetitions are not marked), so ``segments`` are empty; the label and variant
    are in ``Recording.meta["label"]`` / ``["variant"]`` (``squats1`` -> ``squat``, ``STSFast1`` ->
    ``sit_to_stand`` / ``fast``, ``DJAsym2`` -> ``drop_jump`` / ``asymmetric``, ``walkingTO3`` -> ``walking`` /
    ``toe_out``). Segmenting the repetitions (DTW against one reference) is :mod:`torchmotion.align`'s job.

    Args:
        root: the shared data root holding ``opencap-expert1/``, or that folder itself; None: ``$TORCHMOTION_DATA``
            or ``../shared/data``.
        columns: joint names to keep (default: all 35), e.g. ``("arm_flex_r", "hip_flexion_r")``.

    Returns:
        Dataset ``"opencap_expert1"``: subject ``"expert1"``, trial = file stem, 100 Hz, degrees.

    Shape:
        each recording ``values (T, D)``.
    """
    folder = dataset_folder(root, FOLDER, "*.mot")
    recordings = []
    for path in sorted(folder.glob("*.mot")):
        recording = read_mot(path, columns=columns, subject="expert1")
        label, variant = opencap_label(path.stem)
        recording.meta.update(label=label, variant=variant)
        recordings.append(recording)
    return MotionDataset("opencap_expert1", recordings, {"folder": str(folder)})
