"""``torchmotion calibrate``: band values for the online block, fitted on one subject, loadable by OnlineConfig."""

import json
from pathlib import Path

from torchmotion.cli import main
from torchmotion.online import OnlineConfig

REPO = Path(__file__).resolve().parents[1]


def test_calibrate_writes_online_band_values(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(REPO)
    out = tmp_path / "bands.json"
    rc = main(["calibrate", "--config", "configs/paper.yaml", "--tiny", "--subject", "S8", "--out", str(out),
               "--evaluation.max_recordings", "2", "--evaluation.max_train_demos", "30"])
    assert rc == 0, capsys.readouterr().err
    result = json.loads(out.read_text())
    assert result["subject"] == "S8" and set(result["models"]) == {"ppca", "promp"}
    for kind, r in result["models"].items():
        config = OnlineConfig(**r["online"])  # the values go straight into the online block
        assert config.band_knots == (0.2, 0.5, 0.8) and all(a > 0 for a in config.band_scale)
        assert r["elements"] > 0
        for level in r["coverage_pct_in_sample"].values():
            assert set(level["before"]) == set(level["after"]) == {"0.5", "0.8", "0.95", "0.99"}


def test_calibrate_names_an_unknown_subject(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(REPO)
    rc = main(["calibrate", "--config", "configs/paper.yaml", "--tiny", "--subject", "S99",
               "--out", str(tmp_path / "b.json")])
    assert rc == 2 and "S99" in capsys.readouterr().err
