"""Every command that writes ``--out`` checks it before it runs: a missing folder or an existing folder for a file
(an existing file for a folder) is refused at once, the message naming the user's path (issue 18)."""

from __future__ import annotations

import time

import pytest

from torchmotion.cli import main


@pytest.fixture
def inputs(tmp_path):
    (tmp_path / "existing").mkdir()
    (tmp_path / "afile.txt").write_text("x")
    return tmp_path


def _commands(tmp):
    # inputs that would only fail later (absent files, unused configs): the output check must come first
    return {
        "predict": ["predict", "--checkpoint", str(tmp / "db.pt"), "--input", str(tmp / "trial.mot")],
        "fit": ["fit", "--config", str(tmp / "none.yaml")],
        "export": ["export", "--checkpoint", str(tmp / "run.ckpt")],
    }


@pytest.mark.parametrize("command", ["predict", "fit", "export"])
def test_file_outputs_are_checked_before_the_run(inputs, capsys, command):
    base = _commands(inputs)[command]
    for out, expected in [("nodir/x.csv", "the folder 'nodir' does not exist"),
                          (str(inputs / "existing"), "is an existing folder"),
                          (str(inputs / "afile.txt" / "x.csv"), "is a file, not a folder")]:
        start = time.perf_counter()
        assert main([*base, "--out", out]) == 2
        err = capsys.readouterr().err
        assert f"--out {out}: " in err and expected in err, err
        assert time.perf_counter() - start < 5.0
    assert not (inputs / "nodir").exists()


def test_predict_checks_plot_too(inputs, capsys):
    base = _commands(inputs)["predict"]
    assert main([*base, "--out", str(inputs / "ok.csv"), "--plot", "nodir/p.png"]) == 2
    assert "--plot nodir/p.png: the folder 'nodir' does not exist" in capsys.readouterr().err


def test_evaluate_refuses_a_file_as_its_output_folder(inputs, capsys):
    for out in (str(inputs / "afile.txt"), str(inputs / "afile.txt" / "sub")):
        assert main(["evaluate", "--config", "configs/paper.yaml", "--tiny", "--out", out, "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert f"--out {out}: " in err and "file" in err, err
