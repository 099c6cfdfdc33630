"""OpenSim .mot/.sto reader and writer: round trip, atomic write, and every kind of bad input."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from torchmotion.data import DataFileNotFoundError, DataFormatError, Recording
from torchmotion.data import opensim
from torchmotion.data.opensim import read_mot, read_sto, write_mot

HEADER = "trial\nversion=1\nnRows={rows}\nnColumns=4\ninDegrees={deg}\nendheader\n"
LABELS = "time\thip_flexion_r\tarm_flex_r\tpelvis_tx\n"


def mot_text(rows, deg="yes", n_rows=None):
    body = "".join("\t".join(str(v) for v in row) + "\n" for row in rows)
    return HEADER.format(rows=len(rows) if n_rows is None else n_rows, deg=deg) + LABELS + body


GOOD = [[0.00, 5.0, 10.0, 0.1], [0.01, 6.0, 11.0, 0.2], [0.02, 7.5, 12.0, 0.3], [0.03, 9.0, 13.0, 0.4]]


@pytest.fixture
def write(tmp_path):
    def _write(text, name="t.mot"):
        path = tmp_path / name
        path.write_text(text)
        return path

    return _write


def test_read_good_file(write):
    rec = read_mot(write(mot_text(GOOD)), subject="s1")
    assert rec.joint_names == ("hip_flexion_r", "arm_flex_r", "pelvis_tx")
    assert rec.rate == 100.0 and rec.trial == "t" and rec.subject == "s1"
    assert rec.values.dtype == torch.float32 and rec.times.dtype == torch.float64
    np.testing.assert_allclose(rec.values.numpy(), np.array(GOOD)[:, 1:], rtol=1e-6)
    sel = read_mot(write(mot_text(GOOD)), columns=["arm_flex_r", "hip_flexion_r"])
    assert sel.joint_names == ("arm_flex_r", "hip_flexion_r") and float(sel.values[0, 0]) == 10.0


def test_radians_converted_translations_kept(write):
    rows = [[r[0], np.radians(r[1]), np.radians(r[2]), r[3]] for r in GOOD]
    rec = read_mot(write(mot_text(rows, deg="no")))
    np.testing.assert_allclose(rec.values[:, :2].numpy(), np.array(GOOD)[:, 1:3], rtol=1e-5)
    np.testing.assert_allclose(rec.values[:, 2].numpy(), np.array(GOOD)[:, 3], rtol=1e-6)


def test_round_trip_exact(tmp_path):
    T = 57
    times = torch.arange(T, dtype=torch.float64) / 100
    for dtype in (torch.float32, torch.float64):
        values = (torch.randn(T, 3, dtype=torch.float64) * 40).to(dtype)
        rec = Recording(times, values, ("hip_flexion_r", "arm_flex_r", "knee_angle_r"), 100.0, "s", "trial")
        path = write_mot(tmp_path / "out.mot", rec)
        assert path.stat().st_mode & 0o777 != 0o600  # not the mode of a temporary file
        back = read_mot(path, dtype=dtype)
        assert back.joint_names == rec.joint_names and back.rate == 100.0
        assert torch.equal(back.values, rec.values)
        torch.testing.assert_close(back.times, rec.times, atol=1e-10, rtol=0)
    assert read_sto(path).values.shape == (T, 3)


def test_write_is_atomic(tmp_path, monkeypatch):
    rec = read_mot_good(tmp_path)
    target = tmp_path / "keep.mot"
    target.write_text("old content")

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(opensim.np, "savetxt", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        write_mot(target, rec)
    assert target.read_text() == "old content"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.mot", "keep.mot"]  # no temp file left behind
    monkeypatch.undo()
    write_mot(target, rec)
    assert torch.equal(read_mot(target).values, rec.values)
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]


def read_mot_good(tmp_path):
    path = tmp_path / "good.mot"
    path.write_text(mot_text(GOOD))
    return read_mot(path)


def test_missing_file(tmp_path):
    with pytest.raises(DataFileNotFoundError, match="nope.mot: no such file"):
        read_mot(tmp_path / "nope.mot")
    with pytest.raises(FileNotFoundError):
        read_mot(tmp_path / "nope.mot")


def test_malformed_header(write):
    text = mot_text(GOOD).replace("endheader\n", "")
    with pytest.raises(DataFormatError, match=r"t\.mot: malformed header: no 'endheader'"):
        read_mot(write(text))


def test_missing_column_lists_present(write):
    with pytest.raises(DataFormatError, match=r"no column 'knee_angle_r'; columns present: hip_flexion_r, arm_flex_r, pelvis_tx"):
        read_mot(write(mot_text(GOOD)), columns=["hip_flexion_r", "knee_angle_r"])


def test_non_numeric_cell_names_line_and_column(write):
    rows = [list(r) for r in GOOD]
    rows[2][2] = "abc"
    path = write(mot_text(rows))
    # header 6 lines + labels on line 7 -> third data row is line 10
    with pytest.raises(DataFormatError, match=rf"{path.name}, line 10, column 'arm_flex_r': expected a number, found 'abc'"):
        read_mot(path)


def test_nan_row(write):
    rows = [list(r) for r in GOOD]
    rows[1][1:] = ["nan", "NaN", "nan"]
    with pytest.raises(DataFormatError, match=r"line 9, column 'hip_flexion_r': 'nan' is not a finite number \(3 such cells"):
        read_mot(write(mot_text(rows)))


def test_non_increasing_times(write):
    rows = [list(r) for r in GOOD]
    rows[3][0] = 0.02
    with pytest.raises(DataFormatError, match=r"line 11, column 'time': times must increase strictly, found 0.02 after 0.02"):
        read_mot(write(mot_text(rows)))


def test_ragged_row_and_counts(write):
    text = mot_text(GOOD).replace("0.02\t7.5\t12.0\t0.3", "0.02\t7.5\t12.0")
    with pytest.raises(DataFormatError, match=r"line 10: expected 4 values .* found 3"):
        read_mot(write(text))
    with pytest.raises(DataFormatError, match=r"nRows=9 but the table has 4 rows"):
        read_mot(write(mot_text(GOOD, n_rows=9)))
    with pytest.raises(DataFormatError, match="first column label must be 'time'"):
        read_mot(write(mot_text(GOOD).replace("time\t", "t\t")))
    with pytest.raises(DataFormatError, match="no data rows"):
        read_mot(write(mot_text([], n_rows=0)))


def test_real_squats_round_trip(shared_data, tmp_path):
    rec = read_mot(shared_data / "opencap-expert1" / "squats1.mot")
    assert rec.values.shape == (1302, 35) and rec.rate == 100.0
    assert {"hip_flexion_r", "arm_flex_r", "knee_angle_r"} <= set(rec.joint_names)
    reference = np.loadtxt(shared_data / "opencap-expert1" / "squats1.mot", skiprows=11)  # independent parse
    np.testing.assert_allclose(rec.values.double().numpy(), reference[:, 1:], rtol=1e-6, atol=1e-5)
    np.testing.assert_array_equal(rec.times.numpy(), reference[:, 0])
    back = read_mot(write_mot(tmp_path / "squats1.mot", rec))
    assert torch.equal(back.values, rec.values) and back.joint_names == rec.joint_names
