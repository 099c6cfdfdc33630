"""Acclaim .amc reader, skeleton keys and CMU block labels -> Segments."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchmotion.data import DataFileNotFoundError, DataFormatError
from torchmotion.data.acclaim import (
    CMU_SKELETON,
    channel_names,
    labels_to_segments,
    read_amc,
    read_cmu_labels,
    read_skeleton_key,
)

KEY = "root tx ty tz rx ry rz\nrfemur rx ry rz\nrtibia rx\n"


def amc_text(n_frames=3, header=":FULLY-SPECIFIED\n:DEGREES\n"):
    out = ["#!OML:ASF test.asf\n", header]
    for f in range(1, n_frames + 1):
        out.append(f"{f}\n")
        out.append(f"root {f} 0 0 1 2 3\n")
        out.append(f"rfemur {10 * f} -{f}.5 2e-1\n")
        out.append(f"rtibia {20 + f}\n")
    return "".join(out)


@pytest.fixture
def folder(tmp_path):
    (tmp_path / "SkeletonJoints.key").write_text(KEY)
    return tmp_path


def write(folder, text, name="01_01.amc"):
    path = folder / name
    path.write_text(text.replace("\n", "\r\n"))  # CMU files have CRLF line ends
    return path


def test_read_amc_channels_and_values(folder):
    rec = read_amc(write(folder, amc_text()))
    assert rec.joint_names == ("root_tx", "root_ty", "root_tz", "root_rx", "root_ry", "root_rz",
                               "rfemur_rx", "rfemur_ry", "rfemur_rz", "rtibia_rx")
    assert rec.rate == 120.0 and rec.subject == "01" and rec.trial == "01_01"
    np.testing.assert_allclose(rec.values[:, 6].numpy(), [10, 20, 30])
    np.testing.assert_allclose(rec.values[:, 7].numpy(), [-1.5, -2.5, -3.5])
    np.testing.assert_allclose(rec.times.numpy(), np.arange(3) / 120)
    sel = read_amc(write(folder, amc_text()), columns=["rtibia_rx", "rfemur_rx"])
    assert sel.values.tolist() == [[21.0, 10.0], [22.0, 20.0], [23.0, 30.0]]


def test_radians_header_converts_rotations(folder):
    rec = read_amc(write(folder, amc_text(header=":FULLY-SPECIFIED\n:RADIANS\n")))
    assert float(rec.values[0, 0]) == 1.0  # translation untouched
    np.testing.assert_allclose(float(rec.values[0, 9]), np.degrees(21.0), rtol=1e-6)


def test_default_skeleton_is_cmu():
    assert len(channel_names(CMU_SKELETON)) == 62
    assert channel_names(CMU_SKELETON)[:7] == ("root_tx", "root_ty", "root_tz", "root_rx", "root_ry", "root_rz", "lowerback_rx")


@pytest.mark.parametrize(
    "old,new,message",
    [
        ("rtibia 22\n", "rtibia abc\n", r"line 11, column 'rtibia_rx': expected a number, found 'abc'"),
        ("rtibia 22\n", "", r"line 8: frame 2 lacks bones \['rtibia'\]"),
        ("rtibia 22\n", "rtibia 22 1\n", r"line 11: bone 'rtibia' needs 1 values \(rx\), found 2"),
        ("rtibia 22\n", "rknee 22\n", r"line 11: unknown bone 'rknee'"),
        ("2\n", "5\n", r"line 8: frame number 5 where frame 2 was expected"),
        ("rtibia 22\n", "rtibia 22\nrtibia 22\n", r"bone 'rtibia' appears twice in frame 2"),
    ],
)
def test_bad_amc(folder, old, new, message):
    with pytest.raises(DataFormatError, match=message):
        read_amc(write(folder, amc_text().replace(old, new, 1)))


def test_amc_missing_file_and_no_frames(folder):
    with pytest.raises(DataFileNotFoundError):
        read_amc(folder / "none.amc")
    with pytest.raises(DataFormatError, match="no frames"):
        read_amc(write(folder, amc_text(0)))
    with pytest.raises(DataFormatError, match="no column 'lfemur_rx'; columns present: root_tx"):
        read_amc(write(folder, amc_text()), columns=["lfemur_rx"])


def test_skeleton_key_errors(tmp_path):
    (tmp_path / "k.key").write_text("root tx\nbroken\n")
    with pytest.raises(DataFormatError, match=r"k\.key, line 2"):
        read_skeleton_key(tmp_path / "k.key")


def test_labels_to_segments():
    labels = torch.tensor([1, 1, 1, 6, 6, 3])
    segments = labels_to_segments(labels, n_frames=70)  # 6 blocks of 12 -> 72 >= 70 frames
    assert [(s.start, s.end, s.label) for s in segments] == [(0, 36, "jumping_jack"), (36, 60, "twist"), (60, 70, "squat")]
    assert labels_to_segments(torch.tensor([2, 2, 4]), n_frames=24)[-1].end == 24  # one trailing block dropped
    with pytest.raises(DataFormatError, match="3 block labels for 60 frames"):
        labels_to_segments(torch.tensor([1, 1, 1]), n_frames=60)


def test_read_cmu_labels(tmp_path):
    (tmp_path / "l.txt").write_text("1 1 6 6\n3 3\n")
    assert read_cmu_labels(tmp_path / "l.txt").tolist() == [1, 1, 6, 6, 3, 3]
    (tmp_path / "bad.txt").write_text("1 1\n6 x 3\n")
    with pytest.raises(DataFormatError, match=r"bad\.txt, line 2: label 2 is 'x'"):
        read_cmu_labels(tmp_path / "bad.txt")
    (tmp_path / "range.txt").write_text("1 13\n")
    with pytest.raises(DataFormatError, match="expected a class id 1..12"):
        read_cmu_labels(tmp_path / "range.txt")


def test_real_amc_matches_key(shared_data):
    folder = shared_data / "cmu-mocap6" / "amc"
    assert read_skeleton_key(folder / "SkeletonJoints.key") == CMU_SKELETON
    rec = read_amc(folder / "13_30.amc", columns=["rfemur_rx", "rtibia_rx"])
    assert rec.values.shape == (2465, 2)
    labels = read_cmu_labels(shared_data / "cmu-mocap6" / "truelabels" / "13_30.txt")
    segments = labels_to_segments(labels, len(rec), source="13_30")
    assert segments[0].start == 0 and segments[-1].end == 2465
