"""``torchmotion predict`` end to end on a paper-like recording, and its errors."""

from __future__ import annotations

import csv

import pytest
import torch

from tests.online.helpers import motion_recordings, paper_like_database
from torchmotion.cli import main
from torchmotion.data import write_mot
from torchmotion.models.database import write_database_file


def _files(tmp_path):
    data, database = paper_like_database("ppca")
    db_path = database.save(tmp_path / "db.pt")
    # S1/squat_05: the study's onset rule finds its pick-up (at q = 8 deg it finds 5 of the 24 onsets of S1's and
    # S2's squats, even with their subjects in the database: the arm's posture offset, see tests/online/test_onset.py)
    rec = next(r for r in motion_recordings(data) if (r.subject, r.trial) == ("S1", "squat_05"))
    rec_path = tmp_path / "trial.mot"
    write_mot(rec_path, rec)
    return rec, db_path, rec_path


def test_predict_writes_one_row_per_sample_and_a_plot(tmp_path, capsys):
    rec, db_path, rec_path = _files(tmp_path)
    out, png = tmp_path / "pred.csv", tmp_path / "pred.png"
    code = main(["predict", "--checkpoint", str(db_path), "--input", str(rec_path), "--out", str(out),
                 "--plot", str(png), "--online.horizon", "0.2"])
    assert code == 0
    assert "onset" in capsys.readouterr().out
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == rec.values.shape[0]
    assert all(int(r["input_index"]) == int(r["index"]) for r in rows)  # same rate: no resampling
    assert {"phase_squat", "posterior_stoop", "mean_arm_flex_r", "std_hip_flexion_r", "onset"} <= set(rows[0])
    active = [r for r in rows if r["active"] == "1"]
    assert active and all(r["mean_arm_flex_r"] != "" and float(r["std_arm_flex_r"]) > 0 for r in active)
    assert all(r["phase_squat"] == "" for r in rows if r["active"] == "0")
    onsets = {int(r["onset"]) for r in rows if r["detected"] == "1"}
    assert any(abs(o - s.start) <= 25 for o in onsets for s in rec.segments)
    assert png.stat().st_size > 1000 and png.read_bytes()[:4] == b"\x89PNG"


def test_predict_reports_missing_columns(tmp_path, capsys):
    _, db_path, rec_path = _files(tmp_path)
    code = main(["predict", "--checkpoint", str(db_path), "--input", str(rec_path), "--out", str(tmp_path / "x.csv"),
                 "--columns", "arm_flex_r,knee_angle_r"])
    err = capsys.readouterr().err
    assert code == 2 and "knee_angle_r" in err and "hip_flexion_r" in err
    assert not (tmp_path / "x.csv").exists()
    code = main(["predict", "--checkpoint", str(tmp_path / "nope.pt"), "--input", str(rec_path), "--out",
                 str(tmp_path / "x.csv")])
    assert code == 2 and "nope.pt" in capsys.readouterr().err


def test_predict_applies_the_tuned_online_values_of_an_exported_file(tmp_path, monkeypatch):
    """A file written by `torchmotion export` carries tuned OnlineConfig values: predict must run with them."""
    from torchmotion.online import MotionPredictor

    rec, db_path, rec_path = _files(tmp_path)
    raw = torch.load(db_path, weights_only=True)
    raw["online"] = {"process_noise": 3e-6, "conditioning_noise": 0.02, "horizon": 0.1}
    tuned_path = write_database_file(raw, tmp_path / "tuned.pt")
    seen = []
    original_init = MotionPredictor.__init__

    def spy(self, database, config=None, *args, **kwargs):
        seen.append(config)
        original_init(self, database, config, *args, **kwargs)

    monkeypatch.setattr(MotionPredictor, "__init__", spy)
    code = main(["predict", "--checkpoint", str(tuned_path), "--input", str(rec_path), "--out",
                 str(tmp_path / "t.csv"), "--online.horizon", "0.3"])
    assert code == 0
    (config,) = seen
    assert config.process_noise == 3e-6 and config.conditioning_noise == 0.02
    assert config.horizon == 0.3  # the command-line option wins over the file


def test_predict_writes_opensim_storage_that_reads_back(tmp_path, capsys):
    from torchmotion.data import read_sto

    rec, db_path, rec_path = _files(tmp_path)
    csv_path, sto_path, horizon = tmp_path / "pred.csv", tmp_path / "pred.sto", 0.2
    for path in (csv_path, sto_path):
        assert main(["predict", "--checkpoint", str(db_path), "--input", str(rec_path), "--out", str(path),
                     "--online.horizon", str(horizon)]) == 0
    rows = list(csv.DictReader(csv_path.open()))
    sto = read_sto(sto_path, dtype=torch.float64)
    assert sto.values.shape[0] == rec.values.shape[0] == len(rows)
    assert {"arm_flex_r", "hip_flexion_r", "arm_flex_r_std", "active", "posterior_squat"} <= set(sto.joint_names)
    # the time column is the time each prediction is about: the input's time plus the horizon
    torch.testing.assert_close(sto.times, rec.times.double() + horizon, atol=1e-9, rtol=0)
    assert abs(sto.rate - rec.rate) < 1e-6 * rec.rate
    column = {name: sto.values[:, j] for j, name in enumerate(sto.joint_names)}
    active = torch.tensor([r["active"] == "1" for r in rows])
    assert active.any() and (~active).any()
    assert torch.equal(column["active"] == 1, active)
    # inside a motion: the CSV's predicted mean, std and posterior; idle: the last observed angle, std 0
    mean_csv = torch.tensor([float(r["mean_arm_flex_r"]) for r in rows if r["active"] == "1"], dtype=torch.float64)
    torch.testing.assert_close(column["arm_flex_r"][active], mean_csv, rtol=1e-5, atol=1e-4)
    std_csv = torch.tensor([float(r["std_hip_flexion_r"]) for r in rows if r["active"] == "1"], dtype=torch.float64)
    torch.testing.assert_close(column["hip_flexion_r_std"][active], std_csv, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(column["arm_flex_r"][~active], rec.values[~active, 0].double(), rtol=1e-6, atol=1e-6)
    assert (column["hip_flexion_r_std"][~active] == 0).all()
    post_csv = torch.tensor([float(r["posterior_stoop"] or "nan") for r in rows], dtype=torch.float64)
    defined = post_csv.isfinite()
    assert defined[active].all()
    torch.testing.assert_close(column["posterior_stoop"][defined], post_csv[defined], rtol=1e-5, atol=1e-6)
    assert (column["posterior_stoop"][~defined] == 0).all()  # no posterior while idle: 0 in the storage file


def test_predict_at_another_rate_says_so_and_maps_rows_to_input_samples(tmp_path, capsys):
    """A recording at 4x the database's rate: a notice on stderr; each CSV row names its input sample."""
    rec, db_path, _ = _files(tmp_path)
    fast = rec.resample(4 * rec.rate)
    fast_path = tmp_path / "fast.mot"
    write_mot(fast_path, fast)
    out = tmp_path / "fast.csv"
    assert main(["predict", "--checkpoint", str(db_path), "--input", str(fast_path), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    rows = list(csv.DictReader(out.open()))
    n_input = fast.values.shape[0]
    assert f"{fast.rate:g} Hz" in err and f"{rec.rate:g} Hz" in err and "resampled" in err
    assert f"{len(rows)} rows for {n_input} input samples" in err
    assert abs(len(rows) - n_input / 4) <= 1
    for r in rows:
        k = int(r["input_index"])
        assert abs(float(fast.times[k]) - float(r["time"])) <= 0.5 / fast.rate + 1e-9


def test_predict_names_a_checkpoint_that_is_not_a_database(tmp_path, capsys):
    junk = tmp_path / "notes.ckpt"
    junk.write_bytes(b"#not a database\x00\x23" * 10)  # the 'Unsupported operand 35' came from such bytes
    code = main(["predict", "--checkpoint", str(junk), "--input", str(tmp_path / "trial.mot"), "--out",
                 str(tmp_path / "x.csv")])
    err = capsys.readouterr().err
    assert code == 2
    assert f"{junk}: not a torchmotion database (expected a file written by MotionDatabase.save)" in err, err


@pytest.mark.parametrize("device, dtype", [
    ("cpu", torch.float32),
    pytest.param("cuda", torch.float64, marks=pytest.mark.skipif(not torch.cuda.is_available(),
                                                                 reason="needs a CUDA device")),
])
def test_predict_feeds_the_predictor_on_its_device_and_dtype(tmp_path, monkeypatch, device, dtype):
    """The recording goes to the predictor's device and dtype (issue 20), the writers get host tensors back."""
    from torchmotion.online import MotionPredictor

    rec, db_path, rec_path = _files(tmp_path)
    original_init, original_run = MotionPredictor.__init__, MotionPredictor.run
    fed = []

    def moved(self, *args, **kwargs):
        original_init(self, *args, **kwargs)
        self.to(device=device, dtype=dtype)

    def run(self, Y, *args, **kwargs):
        fed.append((Y.device, Y.dtype, self.tables.prior_mean.device, self.tables.prior_mean.dtype))
        return original_run(self, Y, *args, **kwargs)

    monkeypatch.setattr(MotionPredictor, "__init__", moved)
    monkeypatch.setattr(MotionPredictor, "run", run)
    out = tmp_path / "pred.csv"
    assert main(["predict", "--checkpoint", str(db_path), "--input", str(rec_path), "--out", str(out)]) == 0
    ((y_device, y_dtype, p_device, p_dtype),) = fed
    assert (y_device, y_dtype) == (p_device, p_dtype) and p_device.type == device and p_dtype == dtype
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == rec.values.shape[0] and any(r["active"] == "1" for r in rows)
