"""``train/tune.py``: the LightningCLI script runs configs/tune.yaml and saves its config beside its checkpoints."""

from __future__ import annotations

import importlib.util

import pytest
import yaml

from tests.conftest import REPO_ROOT

pytest.importorskip("lightning.pytorch")


def _tune_module():
    spec = importlib.util.spec_from_file_location("tune_script", REPO_ROOT / "train" / "tune.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_tune_script_fits_and_saves_its_config_beside_the_checkpoints(tmp_path):
    tune = _tune_module()
    cli = tune.main([
        "fit", "--config", str(REPO_ROOT / "configs" / "tune.yaml"),
        "--trainer.max_epochs", "1", "--trainer.max_steps", "1",
        f"--trainer.logger.init_args.save_dir={tmp_path}",
        "--data.align", "linear", "--data.n_samples", "40", "--data.max_demos", "7", "--data.max_pairs", "3",
        "--data.fold", "2", "--model.figures", "false", "--data.batch_size", "2",
        "--model.start", "stream", "--model.online", "{onset: soft_dtw, gamma: 50.0}", "--data.lead_in", "60",
        "--model.tune", "[gamma, conditioning_noise]",
    ])
    trainer = cli.trainer
    assert trainer.global_step == 1
    log_dir = tmp_path / "fold0" / "version_0"
    saved = yaml.safe_load((log_dir / "config.yaml").read_text())
    assert saved["data"]["fold"] == 2 and saved["model"]["online"]["onset"] == "soft_dtw"
    assert cli.model.hparams.levels == saved["data"]["levels"]  # given once, in data, and linked into the system
    assert saved["trainer"]["strategy"] == "auto" and saved["trainer"]["devices"] == 1
    checkpoints = sorted(p.name for p in (log_dir / "checkpoints").iterdir())
    assert "last.ckpt" in checkpoints
    assert cli.datamodule.split.test == "S3" and "S3" not in cli.datamodule.split.train
    assert cli.model.params.values()["gamma"] != 50.0  # the predictor's soft-DTW onset put gamma in the graph


def test_tune_script_rejects_abbreviated_options_and_its_help_has_no_raw_markup(capsys, tmp_path):
    tune = _tune_module()
    config = str(REPO_ROOT / "configs" / "tune.yaml")
    assert tune.main(["--config", config, "--data.fold", "1"], run=False).config["data"]["fold"] == 1
    with pytest.raises(SystemExit):
        tune.main(["--config", config, "--data.fol", "1"], run=False)  # not silently --data.fold
    assert "--data.fol" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:  # the subcommand's parser too (the way users run it)
        tune.main(["fit", "--config", config, "--data.fol", "1", "--print_config"])
    assert exit_.value.code != 0 and "--data.fol" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text((REPO_ROOT / "configs" / "tune.yaml").read_text().replace("  fold: 0 ", "  fol: 0 "))
    with pytest.raises(SystemExit) as exit_:  # a key of a config file: named with its file
        tune.main(["fit", "--config", str(bad)])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and f"{bad}: unknown key data.fol" in err, err
    with pytest.raises(SystemExit):
        tune.main(["--help"], run=False)
    text = capsys.readouterr().out
    # the system's and data module's options (Lightning's trainer, optimizer and scheduler texts are theirs)
    ours = text[text.index("\n  --model.database"):text.index("\n  --data.num_workers")]
    assert "``" not in ours and ":class:" not in ours
    # one option's text per option: model_options has its own, not run into model's
    model_help = ours[ours.index("\n  --data.model MODEL"):ours.index("\n  --data.model_options")]
    assert "model_options" not in model_help and "ppca or promp" in model_help


def test_torchmotion_cli_rejects_abbreviated_options(capsys):
    from torchmotion.cli import main

    # the old parser took these as --checkpoint and --out (and returned 2 for the missing file, no SystemExit)
    with pytest.raises(SystemExit) as exit_:
        main(["export", "--check", "missing.ckpt", "--o", "x.pt"])
    assert exit_.value.code == 2 and "--check" in capsys.readouterr().err


@pytest.mark.slow
def test_last_ckpt_is_the_last_epoch_even_when_the_monitor_does_not_improve(tmp_path):
    """With lr 0 val/loss never improves after epoch 0; last.ckpt must still be the last epoch's state."""
    import torch

    tune = _tune_module()
    cli = tune.main([
        "fit", "--config", str(REPO_ROOT / "configs" / "tune.yaml"),
        "--trainer.max_epochs", "3", "--trainer.limit_train_batches", "1", "--trainer.limit_val_batches", "1",
        "--trainer.enable_progress_bar", "false", f"--trainer.logger.init_args.save_dir={tmp_path}",
        "--data.align", "linear", "--data.n_samples", "40", "--data.max_demos", "7", "--data.max_pairs", "3",
        "--model.figures", "false", "--model.lr", "0.0",
    ])
    assert cli.trainer.global_step == 3
    folder = tmp_path / "fold0" / "version_0" / "checkpoints"
    last = torch.load(folder / "last.ckpt", map_location="cpu", weights_only=False)
    assert (last["epoch"], last["global_step"]) == (2, 3)
    best = [p for p in folder.iterdir() if p.name != "last.ckpt"]
    assert [p.name for p in best] == ["epoch=0-step=1.ckpt"]  # the monitored best: the first of equal losses
