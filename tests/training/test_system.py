"""The Lightning tuning system on the analytic toy database: TensorBoard scalars, checkpoints, resuming."""

from __future__ import annotations

import pytest
import torch

L = pytest.importorskip("lightning.pytorch")

from lightning.pytorch.callbacks import Callback, ModelCheckpoint  # noqa: E402
from lightning.pytorch.loggers import TensorBoardLogger  # noqa: E402

from tests.training.toy import ToyDatabase, toy_pair_datasets, toy_system_class  # noqa: E402
from torchmotion.training.checkpoint import CheckpointError, read_checkpoint  # noqa: E402
from torchmotion.training.figures import read_scalars  # noqa: E402
from torchmotion.online.params import PARAMETER_NAMES  # noqa: E402
from torchmotion.training.pairs import collate_pairs  # noqa: E402


ToyTuningSystem = toy_system_class()


def _loaders(rate=10.0):
    train, val = toy_pair_datasets(n=3, rate=rate)
    return (torch.utils.data.DataLoader(train, batch_size=3, shuffle=True, collate_fn=collate_pairs),
            torch.utils.data.DataLoader(val, batch_size=18, collate_fn=collate_pairs))


def _system(**kw):
    system = ToyTuningSystem(lr=0.1, **kw)
    system.set_database(ToyDatabase())
    return system


def _trainer(tmp_path, max_steps, callbacks=(), logger=None):
    return L.Trainer(max_steps=max_steps, enable_progress_bar=False, enable_model_summary=False,
                     logger=logger if logger is not None else False, log_every_n_steps=1,
                     callbacks=list(callbacks), default_root_dir=tmp_path, num_sanity_val_steps=0)


class _StepAtStart(Callback):
    def on_train_start(self, trainer, pl_module):
        self.step = trainer.global_step
        self.values = pl_module.params.values()


def test_tensorboard_holds_the_named_scalars_and_a_figure(tmp_path):
    train, val = _loaders()
    logger = TensorBoardLogger(tmp_path, name="tb")
    system = _system(figures=True)
    before = system.params.values()
    _trainer(tmp_path, 2, logger=logger).fit(system, train, val)
    scalars = read_scalars(logger.log_dir)
    names = ["train/loss", "train/nlpd", "train/cross_entropy", "train/intent_accuracy", "val/loss"]
    names += [f"param/{k}" for k in PARAMETER_NAMES]
    names += [f"val/{m}_{lv}" for m in ("intent_accuracy", "rmse", "nlpd", "lpd", "coverage_95") for lv in (20, 50, 80)]
    names += [f"val/coverage_{q}" for q in (50, 80, 95, 99)]
    missing = [n for n in names if n not in scalars]
    assert not missing, f"missing {missing}; have {sorted(scalars)}"
    assert len(scalars["train/loss"]) == 2
    # the logged parameter is the module's value after the step it was logged at (moved by the optimiser)
    key = "conditioning_noise"
    assert scalars[f"param/{key}"][0][1] == pytest.approx(before[key], rel=1e-6)
    assert system.params.values()[key] != pytest.approx(before[key], rel=1e-6)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(logger.log_dir)
    acc.Reload()
    assert "val/predictions" in acc.Tags()["images"] and "val/reliability" in acc.Tags()["images"]
    coverage = [scalars[f"val/coverage_{q}"][-1][1] for q in (50, 80, 95, 99)]
    assert all(0.0 <= c <= 1.0 for c in coverage) and coverage == sorted(coverage)  # wider bands hold more
    # hp_metric is the validation score, not Lightning's placeholder -1
    assert scalars["hp_metric"][-1][1] == pytest.approx(scalars["val/lpd"][-1][1], rel=1e-6)
    assert scalars["hp_metric"][-1][1] != -1


def test_resume_continues_where_it_stopped_and_reload(tmp_path):
    train, val = _loaders()
    ckpt = ModelCheckpoint(dirpath=tmp_path / "ckpt", save_last=True, every_n_train_steps=1)
    system = _system(figures=False)
    _trainer(tmp_path, 2, [ckpt]).fit(system, train, val)
    stopped = system.params.values()
    last = tmp_path / "ckpt" / "last.ckpt"
    info = read_checkpoint(last)
    assert info.global_step == 2 and info.names == ["squat", "stoop"]
    assert info.online == system.online_config().to_dict()  # the tuned values, as OnlineConfig fields

    probe = _StepAtStart()
    resumed = ToyTuningSystem(lr=0.1, figures=False)  # no database: restored from the checkpoint
    trainer = _trainer(tmp_path, 4, [probe])
    trainer.fit(resumed, train, val, ckpt_path=last)
    assert probe.step == 2 and probe.values == stopped
    assert trainer.global_step == 4
    assert resumed.params.values() != stopped

    again = ToyTuningSystem.from_checkpoint(str(last))
    assert again.params.values() == stopped and again.hparams.lr == 0.1
    assert torch.equal(again.database.stacked().prior_mean, ToyDatabase().stacked().prior_mean)


def test_corrupt_and_mismatched_checkpoints_give_clear_errors(tmp_path):
    train, val = _loaders()
    ckpt = ModelCheckpoint(dirpath=tmp_path / "ckpt", save_last=True)
    _trainer(tmp_path, 1, [ckpt]).fit(_system(figures=False), train, val)
    last = tmp_path / "ckpt" / "last.ckpt"

    truncated = tmp_path / "truncated.ckpt"
    truncated.write_bytes(last.read_bytes()[:200])
    with pytest.raises(CheckpointError, match="truncated.ckpt: not a readable PyTorch checkpoint"):
        read_checkpoint(truncated)
    with pytest.raises(CheckpointError, match="truncated.ckpt"):
        ToyTuningSystem.from_checkpoint(str(truncated))
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        read_checkpoint(tmp_path / "absent.ckpt")

    foreign = tmp_path / "foreign.ckpt"
    torch.save({"state_dict": {"weight": torch.ones(2)}}, foreign)
    with pytest.raises(CheckpointError, match="not a torchmotion tuning checkpoint"):
        read_checkpoint(foreign)

    # mismatched: resuming into a system whose database holds other models
    other = ToyDatabase()
    other.names = ["walk", "jump"]
    system = ToyTuningSystem(figures=False)
    system.set_database(other)
    with pytest.raises(CheckpointError, match="tuned for models"):
        _trainer(tmp_path, 2).fit(system, train, val, ckpt_path=last)

    # a damaged embedded database
    raw = torch.load(last, weights_only=True)
    raw["torchmotion"]["database"] = torch.zeros(10, dtype=torch.uint8)
    damaged = tmp_path / "damaged.ckpt"
    torch.save(raw, damaged)
    with pytest.raises(CheckpointError, match="cannot be read"):
        read_checkpoint(damaged).database(ToyDatabase.load)
