"""``torchmotion datasets``: the listing, one dataset's details, and errors without tracebacks."""

from __future__ import annotations

import json

from torchmotion.cli import main


def test_lists_datasets(capsys, tmp_path):
    assert main(["datasets", "--root", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].split()[:3] == ["dataset", "present", "recordings"]
    paper = next(line for line in lines if line.startswith("paper_like "))
    assert paper.split()[1:4] == ["yes", "181", "275"]
    opencap = next(line for line in lines if line.startswith("opencap_expert1 "))
    assert opencap.split()[1] == "no" and str(tmp_path / "opencap-expert1") in opencap


def test_json_and_shared(capsys, shared_data):
    assert main(["datasets", "--json", "--root", str(shared_data)]) == 0
    rows = {row["name"]: row for row in json.loads(capsys.readouterr().out)}
    assert rows["opencap_expert1"]["present"] is True and rows["opencap_expert1"]["recordings"] == 25


def test_one_dataset(capsys):
    assert main(["datasets", "paper_like", "--json"]) == 0
    detail = json.loads(capsys.readouterr().out)
    assert detail["counts"] == {"lift_knee": 44, "lift_shoulder": 43, "squat": 94, "stoop": 94}
    assert detail["subjects"] == [f"S{i}" for i in range(1, 9)] and detail["rate"] == 100.0


def test_errors_are_messages(capsys, tmp_path):
    assert main(["datasets", "nonsense"]) == 2
    err = capsys.readouterr().err
    assert "unknown dataset 'nonsense'; known datasets: paper_like" in err and "Traceback" not in err
    assert main(["datasets", "opencap_expert1", "--root", str(tmp_path)]) == 2
    assert "not found" in capsys.readouterr().err
