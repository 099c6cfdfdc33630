"""Readers refuse numbers in non-ASCII digits (file and line named) and warn when a file may be cut short."""

from __future__ import annotations

import warnings

import pytest
import torch

from torchmotion.data import DataFormatError, Recording, TruncatedFileWarning, read_mot, write_mot
from torchmotion.data.acclaim import read_amc, read_cmu_labels

KEY = "root tx ty tz rx ry rz\nrfemur rx ry rz\nrtibia rx\n"


def _amc(n_frames=3):
    out = [":FULLY-SPECIFIED\n:DEGREES\n"]
    for f in range(1, n_frames + 1):
        out += [f"{f}\n", f"root {f} 0 0 1 2 3\n", f"rfemur {10 * f} -{f}.5 2e-1\n", f"rtibia {20 + f}.25\n"]
    return "".join(out)


@pytest.fixture
def folder(tmp_path):
    (tmp_path / "SkeletonJoints.key").write_text(KEY)
    return tmp_path


@pytest.mark.parametrize("token", ["²", "1²", "١٢", "１２"])
def test_labels_in_non_ascii_digits_are_a_data_format_error(tmp_path, token):
    path = tmp_path / "13_29.txt"
    path.write_text(f"1 1 2\n2 {token} 3\n", encoding="utf-8")
    with pytest.raises(DataFormatError, match=f"13_29.txt, line 2: label 2 is '{token}'.*ASCII digits"):
        read_cmu_labels(path)


@pytest.mark.parametrize("old, new, message", [
    ("rtibia 22.25", "rtibia ٢٢", r"line 10, column 'rtibia_rx': expected a number in ASCII digits, found '٢٢'"),
    ("rfemur 10 ", "rfemur １0 ", r"line 5, column 'rfemur_rx': .*'１0' \(character '１', U\+FF11\)"),
    ("\n2\n", "\n²\n", r"line 7: expected a number in ASCII digits, found '²'"),
])
def test_amc_numbers_in_non_ascii_digits_are_refused(folder, old, new, message):
    text = _amc()
    assert old in text
    (folder / "01_01.amc").write_text(text.replace(old, new, 1), encoding="utf-8")
    with pytest.raises(DataFormatError, match="01_01.amc, " + message):
        read_amc(folder / "01_01.amc")


def _mot(tmp_path):
    rec = Recording(times=torch.arange(4, dtype=torch.float64) / 100, values=torch.arange(8.0).reshape(4, 2) + 10.5,
                    joint_names=("hip_flexion_r", "knee_angle_r"), rate=100.0)
    return write_mot(tmp_path / "trial.mot", rec)


def test_mot_numbers_in_non_ascii_digits_are_refused(tmp_path):
    path = _mot(tmp_path)
    lines = path.read_text().splitlines()
    cells = lines[-2].split("\t")
    cells[2] = "١٢"
    lines[-2] = "\t".join(cells)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    with pytest.raises(DataFormatError, match=r"trial.mot, line 10, column 'knee_angle_r': expected a number in "
                                              r"ASCII digits, found '١٢'"):
        read_mot(path)


def test_a_file_cut_inside_its_last_number_warns(folder, tmp_path):
    amc = _amc()
    (folder / "cut.amc").write_text(amc[:-2])  # "rtibia 23.25\n" -> "rtibia 23.2": still 1 field
    with pytest.warns(TruncatedFileWarning, match=r"cut.amc, line 14: the file does not end with a line end"):
        rec = read_amc(folder / "cut.amc")
    assert rec.values[-1, -1] == pytest.approx(23.2)
    mot = _mot(tmp_path)
    mot.write_bytes(mot.read_bytes()[:-3])
    with pytest.warns(TruncatedFileWarning, match="trial.mot"):
        read_mot(mot)
    labels = tmp_path / "13_29.txt"
    labels.write_text("1 1 2\n2 2 1")
    with pytest.warns(TruncatedFileWarning, match="13_29.txt"):
        read_cmu_labels(labels)


def test_complete_files_do_not_warn(folder, tmp_path):
    (folder / "ok.amc").write_text(_amc().replace("\n", "\r\n"))
    (tmp_path / "13_29.txt").write_text("1 1 2\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error", TruncatedFileWarning)
        read_amc(folder / "ok.amc")
        read_mot(_mot(tmp_path))
        read_cmu_labels(tmp_path / "13_29.txt")


def test_cut_inside_the_last_frame_fails_its_field_or_bone_count(folder):
    amc = _amc()
    cut = amc[: amc.rindex("rtibia")] + "rtib"
    (folder / "bones.amc").write_text(cut)
    with pytest.raises(DataFormatError, match="bones.amc"):
        read_amc(folder / "bones.amc")
    cut = amc[: amc.rindex("rfemur") + len("rfemur 30 -3.5")]
    (folder / "fields.amc").write_text(cut)
    with pytest.raises(DataFormatError, match="bones|fields.amc.*needs 3 values"):
        read_amc(folder / "fields.amc")
