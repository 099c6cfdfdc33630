"""End-to-end smoke test of ``torchmotion evaluate`` on the tiny version of the paper config."""

import json
import time
from pathlib import Path

import pytest

import torchmotion.online
from torchmotion.cli import main

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(not hasattr(torchmotion.online, "MotionPredictor"), reason="torchmotion.online not there yet")
def test_evaluate_tiny_end_to_end(tmp_path, monkeypatch):
    monkeypatch.chdir(REPO)  # config paths resolve against the cwd
    start = time.perf_counter()
    rc = main(["evaluate", "--config", "configs/paper.yaml", "--tiny", "--out", str(tmp_path), "--no-progress"])
    elapsed = time.perf_counter() - start
    assert rc == 0
    results = json.loads((tmp_path / "results.json").read_text())
    md = (tmp_path / "report.md").read_text()
    for kind in ("ppca", "promp"):
        k = results["models"][kind]
        # the tiny run holds out one recording with two labelled demonstrations, three levels each
        assert k["onset"]["n_segments"] == 2
        assert k["intent"]["all"]["instances"] == 6
        t = k["intent"]["all"]
        assert t["onset_failures"] + t["iekf_failures"] + t["registered"] == 6
        assert k["prediction"]["0.8"]["oracle"]["n"] > 0
    assert "IV-A Onset detection" in md and "IV-D Prediction" in md
    assert results["config"]["_mode"] == "tiny"
    print(f"tiny evaluate took {elapsed:.1f} s")


def test_evaluate_reports_bad_config_without_traceback(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("evaluation: {levels: [2.0]}\n")
    assert main(["evaluate", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "levels" in capsys.readouterr().err
    assert main(["evaluate", "--config", str(tmp_path / "missing.yaml")]) == 2


def test_evaluate_takes_the_tuned_online_values_of_an_exported_file(tmp_path, monkeypatch):
    from tests.online.helpers import paper_like_database
    from torchmotion.models.database import write_database_file

    _, database = paper_like_database("ppca")
    raw = database.to_dict()
    raw["online"] = {"process_noise": 2.5e-5, "conditioning_noise": 0.05}
    tuned = write_database_file(raw, tmp_path / "tuned.pt")  # a hand-made export: checksummed like a real one
    monkeypatch.chdir(REPO)
    rc = main(["evaluate", "--config", "configs/paper.yaml", "--tiny", "--out", str(tmp_path / "o"), "--no-progress",
               "--no-figures", "--tuned", str(tuned)])
    assert rc == 0
    results = json.loads((tmp_path / "o" / "results.json").read_text())
    assert results["config"]["online"] == {"process_noise": 2.5e-5, "conditioning_noise": 0.05}

    plain = tmp_path / "plain.pt"
    database.save(plain)
    assert main(["evaluate", "--config", "configs/paper.yaml", "--tiny", "--out", str(tmp_path / "p"),
                 "--tuned", str(plain)]) == 2
