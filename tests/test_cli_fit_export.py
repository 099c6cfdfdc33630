"""``torchmotion fit`` and ``torchmotion export`` end to end on tiny data."""

from __future__ import annotations

import math
import re

import pytest
import torch

from torchmotion.cli import main

L = pytest.importorskip("lightning.pytorch")


def _tiny_database():
    from torchmotion.models import MotionDatabase

    g = torch.Generator().manual_seed(0)
    s = torch.linspace(0, 1, 20, dtype=torch.float64)
    base = torch.stack([60 * torch.sin(math.pi * s), 30 * torch.sin(math.pi * s) ** 2], -1)
    demos = {}
    for k, (label, amp) in enumerate((("squat", 1.0), ("stoop", 0.5))):
        x = amp * base + torch.randn(8, 1, 2, generator=g, dtype=torch.float64) * 3
        x = x + torch.randn(8, 20, 2, generator=g, dtype=torch.float64) * 0.5
        demos[label] = (x, torch.full((8,), 1.9 + 0.2 * k, dtype=torch.float64))
    db = MotionDatabase.from_aligned(demos, model="ppca", joint_names=("hip", "arm"), rate=10.0, n_latent=2)
    return db, demos


def _tuned_checkpoint(tmp_path):
    from lightning.pytorch.callbacks import ModelCheckpoint

    from torchmotion.training.pairs import PairDataset, collate_pairs
    from torchmotion.training.system import TuningSystem

    db, demos = _tiny_database()
    # the demos are aligned on 20 samples, played at the database's 10 Hz
    pairs = PairDataset([(x[i], k, 10.0) for k, (x, _) in enumerate(demos.values()) for i in range(3)])
    loader = torch.utils.data.DataLoader(pairs, batch_size=6, collate_fn=collate_pairs)
    system = TuningSystem(lr=0.2, figures=False, online={"phase": "iekf_paper"},
                          tune=("process_noise", "initial_variance", "noise_scale", "conditioning_noise",
                                "observation_noise_scale"))
    system.set_database(db)
    ckpt = ModelCheckpoint(dirpath=tmp_path / "ckpt", save_last=True)
    L.Trainer(max_steps=2, enable_progress_bar=False, enable_model_summary=False, logger=False,
              callbacks=[ckpt], limit_val_batches=0, default_root_dir=tmp_path).fit(system, loader)
    return tmp_path / "ckpt" / "last.ckpt", system, db


def test_export_database_holds_the_tuned_values(tmp_path):
    from torchmotion.models import MotionDatabase
    from torchmotion.online import MotionPredictor
    from torchmotion.training.export import load_tuned

    ckpt, system, db = _tuned_checkpoint(tmp_path)
    tuned = system.tuned_values()  # OnlineConfig fields
    assert tuned["observation_noise_scale"] != 1.0 and tuned["process_noise"] != system.config.process_noise
    out = tmp_path / "tuned.pt"
    assert main(["export", "--checkpoint", str(ckpt), "--out", str(out)]) == 0
    plain = MotionDatabase.load(out)  # an ordinary database file for every reader, the fitted models unchanged
    assert plain.names == ["squat", "stoop"]
    for before, after in zip(db.models, plain.models):
        assert torch.equal(after.prior_mean.double(), before.prior_mean.double())
    # torchmotion predict reads the exported file like any database
    from torchmotion.data import Recording, write_mot

    x = torch.cat([torch.zeros(5, 2, dtype=torch.float64), db.models[0].mean(torch.linspace(0, 1, 20)).double()])
    mot = write_mot(tmp_path / "stream.mot", Recording(torch.arange(25, dtype=torch.float64) / 10.0, x,
                                                       ("hip", "arm"), 10.0, "s", "t"))
    assert main(["predict", "--checkpoint", str(out), "--input", str(mot), "--out", str(tmp_path / "p.csv")]) == 0
    assert len((tmp_path / "p.csv").read_text().splitlines()) == 26
    database, online = load_tuned(out)
    assert online.phase == "iekf_paper"  # the settings it was tuned with travel with the values
    for name, value in tuned.items():
        assert getattr(online, name) == pytest.approx(value, rel=1e-12), name
    # nothing is translated: the loaded predictor's parameters are the tuned ones
    rebuilt = MotionPredictor(database, online, dtype=torch.float64)
    for name, value in system.params.values().items():
        assert rebuilt.params.values()[name] == pytest.approx(value, rel=1e-12), name


def test_export_rejects_corrupt_and_foreign_files(tmp_path, capsys):
    db, _ = _tiny_database()
    foreign = tmp_path / "db.pt"
    db.save(foreign)
    assert main(["export", "--checkpoint", str(foreign), "--out", str(tmp_path / "x.pt")]) == 2
    err = capsys.readouterr().err
    assert "not a torchmotion tuning checkpoint" in err and "database file" in err
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"\x00not a checkpoint at all")
    assert main(["export", "--checkpoint", str(junk), "--out", str(tmp_path / "x.pt")]) == 2
    assert "junk.ckpt: not a readable PyTorch checkpoint" in capsys.readouterr().err
    assert not (tmp_path / "x.pt").exists()


def test_fit_learns_a_database_from_a_minimal_config(tmp_path, capsys):
    from torchmotion.models import MotionDatabase

    config = tmp_path / "fit.yaml"
    config.write_text("dataset: {name: paper_like, options: {seed: 1}}\nmodels: {promp: {n_basis: 8}}\n"
                      "align: {method: linear, n_samples: 40}\nevaluation: {max_train_demos: 4}\n")
    out = tmp_path / "db.pt"
    assert main(["fit", "--config", str(config), "--model", "promp", "--subjects", "S1,S2", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "learned promp models ['squat', 'stoop'] from 2 subject(s)" in captured.out
    # it says how long it took (wall and CPU) and where it wrote; what it did goes to stderr, not stdout
    assert re.search(r"in [0-9.]+ s wall, [0-9.]+ s CPU -> " + re.escape(str(out)), captured.out)
    assert "aligned 4 squat demonstrations (linear" in captured.err and "aligned" not in captured.out
    db = MotionDatabase.load(out)
    assert db.names == ["squat", "stoop"] and db.rate == 100.0 and len(db.joint_names) == 2
    assert type(db.models[0]).__name__ == "ProMP"


def test_fit_errors_name_the_problem(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("dataset: {name: paper_like}\nmodel: {ppca: {}}\n")  # 'model' is not a key
    assert main(["fit", "--config", str(bad), "--out", str(tmp_path / "x.pt")]) == 2
    assert "unknown key 'model'" in capsys.readouterr().err
    ok = tmp_path / "ok.yaml"
    ok.write_text("dataset: {name: paper_like}\n")
    assert main(["fit", "--config", str(ok), "--subjects", "S1,S99", "--out", str(tmp_path / "x.pt")]) == 2
    assert "['S99'] not in dataset" in capsys.readouterr().err
    assert not (tmp_path / "x.pt").exists()
