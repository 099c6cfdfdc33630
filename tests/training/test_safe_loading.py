"""Every checkpoint path loads with weights_only=True, whatever TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD says (issue 18).

A crafted checkpoint whose unpickling would create a marker folder is given to each public load path with the
variable set; the marker must never appear. The same file loaded with ``weights_only=False`` does create it, so
the payload is live.
"""

from __future__ import annotations

import importlib.util
import os

import pytest
import torch

L = pytest.importorskip("lightning.pytorch")

from lightning.pytorch.callbacks import ModelCheckpoint  # noqa: E402

from tests.conftest import REPO_ROOT  # noqa: E402
from tests.training.toy import ToyDatabase, toy_pair_datasets, toy_system_class  # noqa: E402
from torchmotion.training.checkpoint import CheckpointError, read_checkpoint  # noqa: E402
from torchmotion.training.pairs import collate_pairs  # noqa: E402

ToyTuningSystem = toy_system_class()


class _MakesMarker:
    """Unpickling this calls ``os.mkdir(marker)``: what an attacker's code would do."""

    def __init__(self, marker) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


def _evil_checkpoint(path, marker):
    torch.save({"state_dict": {}, "hyper_parameters": {}, "torchmotion": {"format": 1}, "pytorch-lightning_version":
                "2.6.0", "global_step": 0, "epoch": 0, "loops": {}, "payload": _MakesMarker(marker)}, path)
    return path


def _loaders():
    train, val = toy_pair_datasets(n=3, rate=10.0)
    return (torch.utils.data.DataLoader(train, batch_size=3, collate_fn=collate_pairs),
            torch.utils.data.DataLoader(val, batch_size=18, collate_fn=collate_pairs))


def _trainer(tmp_path, callbacks=()):
    return L.Trainer(max_steps=1, enable_progress_bar=False, enable_model_summary=False, logger=False,
                     callbacks=list(callbacks), default_root_dir=tmp_path, num_sanity_val_steps=0)


@pytest.fixture
def forced_unsafe(monkeypatch):
    monkeypatch.setenv("TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD", "1")


def test_the_payload_is_live(tmp_path):
    evil = _evil_checkpoint(tmp_path / "evil.ckpt", tmp_path / "marker")
    torch.load(evil, weights_only=False)
    assert (tmp_path / "marker").is_dir()


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_trainer_paths_refuse_the_pickle(tmp_path, forced_unsafe):
    marker = tmp_path / "marker"
    evil = _evil_checkpoint(tmp_path / "evil.ckpt", marker)
    train, val = _loaders()
    system = ToyTuningSystem(figures=False)
    system.set_database(ToyDatabase())
    with pytest.raises(CheckpointError, match="evil.ckpt: refused.*weights_only=True"):
        _trainer(tmp_path).test(system, val, ckpt_path=evil)
    assert not marker.exists()
    with pytest.raises(CheckpointError, match="evil.ckpt: refused"):
        _trainer(tmp_path).fit(system, train, val, ckpt_path=evil)
    assert not marker.exists()
    with pytest.raises(Exception):
        ToyTuningSystem.load_from_checkpoint(evil)  # no weights_only given: forced True all the same
    assert not marker.exists()
    with pytest.raises(CheckpointError, match="evil.ckpt"):
        ToyTuningSystem.from_checkpoint(str(evil))
    with pytest.raises(CheckpointError, match="evil.ckpt"):
        read_checkpoint(evil)
    assert not marker.exists()


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_database_and_export_paths_refuse_the_pickle(tmp_path, forced_unsafe):
    from torchmotion.cli import main

    marker = tmp_path / "marker"
    evil = _evil_checkpoint(tmp_path / "evil.pt", marker)
    from torchmotion.models import DatabaseFormatError, MotionDatabase
    from torchmotion.training.export import load_tuned

    with pytest.raises(DatabaseFormatError, match="evil.pt: not a torchmotion database"):
        MotionDatabase.load(evil)
    with pytest.raises(DatabaseFormatError):
        load_tuned(evil)
    assert main(["export", "--checkpoint", str(evil), "--out", str(tmp_path / "x.pt")]) == 2
    assert main(["predict", "--checkpoint", str(evil), "--input", str(tmp_path / "none.mot"),
                 "--out", str(tmp_path / "x.csv")]) == 2
    assert not marker.exists()


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::UserWarning")
def test_tune_script_test_and_fit_refuse_the_pickle(tmp_path, forced_unsafe):
    spec = importlib.util.spec_from_file_location("tune_script", REPO_ROOT / "train" / "tune.py")
    tune = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tune)
    marker = tmp_path / "marker"
    evil = _evil_checkpoint(tmp_path / "evil.ckpt", marker)
    common = ["--config", str(REPO_ROOT / "configs" / "tune.yaml"), f"--trainer.logger.init_args.save_dir={tmp_path}",
              "--trainer.max_steps", "1", "--data.align", "linear", "--data.n_samples", "40", "--data.max_demos", "7",
              "--data.max_pairs", "3", "--model.figures", "false", "--ckpt_path", str(evil)]
    for command in ("test", "fit"):
        with pytest.raises(CheckpointError, match="evil.ckpt: refused"):
            tune.main([command, *common])
        assert not marker.exists(), command


def test_unreadable_embedded_database_names_the_checkpoint(tmp_path):
    train, val = _loaders()
    ckpt = ModelCheckpoint(dirpath=tmp_path / "ckpt", save_last=True)
    system = ToyTuningSystem(figures=False)
    system.set_database(ToyDatabase())
    _trainer(tmp_path, [ckpt]).fit(system, train, val)
    raw = torch.load(tmp_path / "ckpt" / "last.ckpt", weights_only=True)
    raw["torchmotion"]["database"] = torch.arange(64, dtype=torch.uint8)
    damaged = tmp_path / "damaged.ckpt"
    torch.save(raw, damaged)
    for load in (lambda: read_checkpoint(damaged).database(),  # the real MotionDatabase loader
                 lambda: read_checkpoint(damaged).database(ToyDatabase.load),
                 lambda: ToyTuningSystem.from_checkpoint(str(damaged)),
                 lambda: _trainer(tmp_path).test(ToyTuningSystem(figures=False), val, ckpt_path=damaged)):
        with pytest.raises(CheckpointError) as info:
            load()
        message = str(info.value)
        assert message.startswith(f"{damaged}: the embedded database cannot be read"), message
        assert "/tmp" not in message.replace(str(tmp_path), "") and "database.pt" not in message, message
