"""One config system: fit, evaluate and predict take dotted overrides, --print_config, typed and checked."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml

from torchmotion.cli import main, parse_args
from torchmotion.online import OnlineConfig

REPO_ROOT = Path(__file__).resolve().parents[1]
PAPER = str(REPO_ROOT / "configs" / "paper.yaml")


def _printed(capsys, argv: list[str]) -> dict:
    assert main(argv) == 0
    return yaml.safe_load(capsys.readouterr().out)


def test_evaluate_prints_the_merged_config_with_the_overrides(capsys):
    cfg = _printed(capsys, ["evaluate", "--config", PAPER, "--print_config", "--online.q_deg", "12",
                            "--evaluation.folds", "2", "--align.method", "linear", "--evaluation.mhe", "false"])
    assert cfg["online"]["q_deg"] == 12.0 and cfg["evaluation"]["folds"] == 2
    assert cfg["align"] == {"method": "linear", "n_samples": 100} and cfg["evaluation"]["mhe"] is False
    assert cfg["online"]["window"] == OnlineConfig().window  # every online field, with its default
    assert cfg["labels"] == ["squat", "stoop"]


def test_printed_config_reads_back_and_file_and_overrides_compose(tmp_path, capsys):
    printed = _printed(capsys, ["evaluate", "--config", PAPER, "--print_config", "--online.q_deg", "12"])
    path = tmp_path / "printed.yaml"
    path.write_text(yaml.safe_dump(printed))
    assert _printed(capsys, ["evaluate", "--config", str(path), "--print_config"]) == printed
    mine = tmp_path / "mine.yaml"
    mine.write_text("name: mine\nonline: {q_deg: 15, window: 20}\nevaluation: {folds: 1}\n")
    cfg = _printed(capsys, ["evaluate", "--config", str(mine), "--print_config", "--online.q_deg", "12"])
    assert cfg["online"]["q_deg"] == 12.0  # the command line wins over the file
    assert cfg["online"]["window"] == 20 and cfg["evaluation"]["folds"] == 1 and cfg["name"] == "mine"
    # --quick applies the file's quick block (here the defaults': 2 folds), then the command line
    cfg = _printed(capsys, ["evaluate", "--config", str(mine), "--quick", "--print_config"])
    assert cfg["evaluation"]["folds"] == 2
    cfg = _printed(capsys, ["evaluate", "--config", str(mine), "--quick", "--print_config", "--evaluation.folds", "3"])
    assert cfg["evaluation"]["folds"] == 3


def test_the_parsed_config_keeps_only_changed_online_values():
    args = parse_args(["evaluate", "--config", PAPER, "--online.q_deg", "12", "--online.window", "30",
                       "--out", "somewhere"])
    assert args.cfg["online"] == {"q_deg": 12.0}  # window 30 is the default: reports list what changed
    assert args.out == "somewhere" and args.cfg["_path"] == str(Path(PAPER).resolve())
    assert not hasattr(args, "online")  # the config is in args.cfg only


def test_unknown_or_mistyped_options_are_errors_naming_them(capsys):
    for argv, needle in ((["--online.q_de", "12"], "--online.q_de"),  # a typo, not a prefix of q_deg
                         (["--online.q_deg", "twelve"], "online.q_deg"),
                         (["--evaluation.fold", "2"], "--evaluation.fold"),
                         (["--evaluation.mhe", "maybe"], "evaluation.mhe")):
        with pytest.raises(SystemExit) as exit_:
            main(["evaluate", "--config", PAPER, *argv])
        assert exit_.value.code == 2 and needle in capsys.readouterr().err
    assert main(["evaluate", "--config", PAPER, "--online.onset", "fast"]) == 2  # OnlineConfig's own check
    assert "OnlineConfig.onset" in capsys.readouterr().err


@pytest.mark.parametrize("text, key", [("evaluaton: {folds: 1}\n", "'evaluaton'"),
                                       ("online: {q_dg: 3}\n", "online.q_dg"),
                                       ("evaluation: {end_slack: '50'}\n", "evaluation.end_slack"),
                                       ("online: {window: 2.5}\n", "online.window")])
def test_bad_config_files_are_errors_naming_the_file_and_the_key(tmp_path, capsys, text, key):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    assert main(["evaluate", "--config", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and key in err, err
    assert not (tmp_path / "o").exists()


def test_fit_takes_the_keys_it_reads_and_no_others(capsys):
    cfg = _printed(capsys, ["fit", "--print_config", "--align.method", "linear", "--labels", "[squat]"])
    assert cfg["align"]["method"] == "linear" and cfg["labels"] == ["squat"]
    assert set(cfg) == {"dataset", "joints", "labels", "models", "align"}  # printing needs no --out either
    with pytest.raises(SystemExit) as exit_:
        main(["fit", "--out", "x.pt", "--evaluation.folds", "2"])  # fit runs no folds
    assert exit_.value.code == 2 and "--evaluation.folds" in capsys.readouterr().err


def test_predict_has_an_option_per_online_field(capsys):
    with pytest.raises(SystemExit):
        main(["predict", "--help"])
    text = capsys.readouterr().out
    for field in dataclasses.fields(OnlineConfig):
        assert f"--online.{field.name} " in text, field.name
    assert "``" not in text and ":meth:" not in text
    cfg = _printed(capsys, ["predict", "--print_config", "--online.phase", "mhe", "--config",
                            str(REPO_ROOT / "configs" / "cmu.yaml")])
    assert set(cfg) == {"online"} and cfg["online"]["phase"] == "mhe"
    assert cfg["online"]["q_deg"] == 15.0  # configs/cmu.yaml's online block


def test_fit_evaluate_predict_and_tune_share_the_override_syntax(capsys):
    """The `--help` of each says so and lists a dotted option (tune.py's is LightningCLI's)."""
    for command, option in (("fit", "--align.method"), ("evaluate", "--online.q_deg"), ("predict", "--online.q_deg")):
        with pytest.raises(SystemExit) as exit_:
            main([command, "--help"])
        assert exit_.value.code == 0
        text = capsys.readouterr().out
        assert option in text and "--print_config" in text and "train/tune.py" in text
