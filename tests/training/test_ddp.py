"""Scale-out is Lightning's: a tiny tuning on 2 CPU processes (DDP over gloo) ends with equal parameters."""

from __future__ import annotations

import json

import pytest
import torch

L = pytest.importorskip("lightning.pytorch")

from lightning.pytorch.callbacks import Callback  # noqa: E402

from tests.training.toy import ToyDatabase, toy_pair_datasets, toy_system_class  # noqa: E402
from torchmotion.training.pairs import collate_pairs  # noqa: E402


class RecordParameters(Callback):
    """Each rank writes its final raw parameters (and world size) to ``folder/rank<k>.json``."""

    def __init__(self, folder: str) -> None:
        self.folder = folder

    def on_train_end(self, trainer, pl_module) -> None:
        values = {n: float(p.detach()) for n, p in pl_module.params.named_parameters()}
        with open(f"{self.folder}/rank{trainer.global_rank}.json", "w") as f:
            json.dump({"world": trainer.world_size, "step": trainer.global_step, "raw": values}, f)


@pytest.mark.slow
def test_two_process_ddp_on_gloo_ends_with_equal_parameters(tmp_path):
    train, _ = toy_pair_datasets(n=4, rate=8.0)
    loader = torch.utils.data.DataLoader(train, batch_size=2, collate_fn=collate_pairs)
    system = toy_system_class()(lr=0.1, figures=False)
    system.set_database(ToyDatabase())
    initial = {n: float(p.detach()) for n, p in system.params.named_parameters()}
    trainer = L.Trainer(accelerator="cpu", devices=2, num_nodes=1, strategy="ddp_spawn", max_steps=2,
                        enable_progress_bar=False, enable_model_summary=False, logger=False,
                        enable_checkpointing=False, callbacks=[RecordParameters(str(tmp_path))],
                        limit_val_batches=0, default_root_dir=tmp_path)
    trainer.fit(system, loader)
    ranks = [json.loads((tmp_path / f"rank{k}.json").read_text()) for k in range(2)]
    assert [r["world"] for r in ranks] == [2, 2] and [r["step"] for r in ranks] == [2, 2]
    assert ranks[0]["raw"] == ranks[1]["raw"]  # exactly equal: gradients were all-reduced
    moved = [n for n in system.params.tuned if ranks[0]["raw"][f"raw_{n}"] != initial[f"raw_{n}"]]
    assert moved == list(system.params.tuned)


@pytest.mark.slow
def test_ddp_on_a_real_fold_leaves_a_parameter_the_pipeline_does_not_read_alone(tmp_path):
    """The fold data module (paper-like, fold 0, a small slice) and the tuning system on 2 CPU processes, asked to
    tune gamma too, which a labelled onset never reads (no onset detection runs): a warning says so, gamma keeps
    its value, the others move, and both ranks end with equal parameters."""
    from torchmotion.online import OnlineConfig
    from torchmotion.online.params import OnlineParameters
    from torchmotion.training.datamodule import FoldDataModule
    from torchmotion.training.system import TuningSystem

    data = FoldDataModule(fold=0, align="linear", n_samples=40, max_demos=7, max_pairs=4, batch_size=2,
                          eval_batch_size=4)
    with pytest.warns(UserWarning, match=r"\['gamma'\] are not read"):
        system = TuningSystem(tune=["conditioning_noise", "belief_obs_weight", "gamma"], lr=0.1, max_future=20,
                              figures=False)
    assert system.tuned == ("conditioning_noise", "belief_obs_weight")
    initial = {n: float(p.detach())
               for n, p in OnlineParameters.from_config(OnlineConfig(), 100.0, torch.float64).named_parameters()}
    trainer = L.Trainer(accelerator="cpu", devices=2, num_nodes=1, strategy="ddp_spawn", max_steps=2,
                        enable_progress_bar=False, enable_model_summary=False, logger=False,
                        enable_checkpointing=False, callbacks=[RecordParameters(str(tmp_path))],
                        limit_val_batches=0, default_root_dir=tmp_path)
    trainer.fit(system, datamodule=data)
    ranks = [json.loads((tmp_path / f"rank{k}.json").read_text()) for k in range(2)]
    assert [r["world"] for r in ranks] == [2, 2] and [r["step"] for r in ranks] == [2, 2]
    assert ranks[0]["raw"] == ranks[1]["raw"]
    assert ranks[0]["raw"]["raw_gamma"] == initial["raw_gamma"]
    for name in ("conditioning_noise", "belief_obs_weight"):
        assert ranks[0]["raw"][f"raw_{name}"] != initial[f"raw_{name}"], name
