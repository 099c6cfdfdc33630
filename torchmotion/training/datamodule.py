"""The fold data module: models learned on training subjects, noise tuned on others, scored on the held-out one.

For fold ``k`` of a dataset's sorted subjects (:func:`~torchmotion.training.pairs.fold_split`):

- ``database`` — one model per motion learned (closed form / EM) on the *training* subjects only;
- ``train_dataloader`` — the *tuning* subjects' demonstrations, cut at a random progress point at every visit;
- ``val_dataloader`` — the tuning subjects' demonstrations at the fixed levels (20/50/80 %);
- ``test_dataloader`` — the *held-out* subject's demonstrations at the fixed levels; seen by neither the models
  nor the tuning.
"""

from __future__ import annotations

from collections.abc import Sequence

import lightning.pytorch as L
import torch

from torchmotion._progress import log
from torchmotion.training.learn import learn_database, load_dataset
from torchmotion.training.pairs import FoldSplit, PairDataset, collate_pairs, fold_split

__all__ = ["FoldDataModule"]


class FoldDataModule(L.LightningDataModule):
    """(observed prefix, future) pairs of one cross-validation fold.

    Args:
        dataset: dataset registry name (paper_like is embedded).
        root: folder of a dataset that reads files.
        options: dataset loader options (paper_like: seed, ...).
        joints: joint names to keep (None = all).
        labels: motions of the database (None = all labels of the dataset).
        fold: index of the held-out subject among the sorted subjects.
        n_tune: number of tuning subjects (taken cyclically after the held-out one).
        model: model kind of the database, ppca or promp.
        model_options: constructor options of the model (ppca: n_latent; promp: n_basis, ...).
        align: demonstration alignment method (ltw_nlaaf, dba, linear).
        n_samples: phase grid of the models.
        max_demos: at most this many training demonstrations per label (None = all).
        max_pairs: at most this many tuning / test demonstrations (None = all; for quick runs).
        batch_size: pairs per training batch.
        eval_batch_size: pairs per validation / test batch.
        progress_low: lower end of the random cut during training (fraction of the demonstration).
        progress_high: upper end of the random cut during training.
        levels: fixed cuts of validation and test.
        lead_in: samples of the recording before each labelled onset served with every pair (for the system's
            soft-DTW onset; 0 = none).
        num_workers: DataLoader workers.
    """

    def __init__(
        self,
        dataset: str = "paper_like",
        root: str | None = None,
        options: dict | None = None,
        joints: list[str] | None = None,
        labels: list[str] | None = None,
        fold: int = 0,
        n_tune: int = 1,
        model: str = "ppca",
        model_options: dict | None = None,
        align: str = "linear",
        n_samples: int = 100,
        max_demos: int | None = None,
        max_pairs: int | None = None,
        batch_size: int = 8,
        eval_batch_size: int = 72,
        progress_low: float = 0.15,
        progress_high: float = 0.85,
        levels: Sequence[float] = (0.2, 0.5, 0.8),
        lead_in: int = 0,
        num_workers: int = 0,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        self.database = None
        self.split: FoldSplit | None = None
        self._datasets: dict[str, PairDataset] = {}

    def setup(self, stage: str | None = None) -> None:
        if self.database is not None:
            return
        h = self.hparams
        log.info("tuning set-up: loading dataset %r", h.dataset)
        data = load_dataset(h.dataset, h.root, h.options, h.joints)
        self.split = fold_split(data.subjects, h.fold, h.n_tune)
        log.info("fold %d: %s models learned on %s, noise tuned on %s, %s held out", h.fold, h.model,
                 ", ".join(self.split.train), ", ".join(self.split.tune), self.split.test)
        self.database = learn_database(data, h.labels, self.split.train, h.model, h.model_options, h.align,
                                       h.n_samples, h.max_demos)
        index = {name: k for k, name in enumerate(self.database.names)}

        def demos(subjects):
            out = []
            for r in data.recordings:
                if r.subject not in subjects:
                    continue
                for seg in r.segments:
                    if seg.label in index:
                        demo = (r.values[seg.start:seg.end].to(torch.float64), index[seg.label], r.rate)
                        if h.lead_in:
                            demo += (r.values[max(0, seg.start - h.lead_in):seg.start].to(torch.float64),)
                        out.append(demo)
            return out[: h.max_pairs] if h.max_pairs else out

        tune, test = demos(self.split.tune), demos([self.split.test])
        for name, subjects in (("tune", tune), ("test", test)):
            if not subjects:
                raise ValueError(f"fold {h.fold} of {h.dataset!r}: no {name} demonstrations of {list(index)}")
        self._datasets = {
            # every sample: the objective runs the predictor's step at the database's rate
            "train": PairDataset(tune, None, h.progress_low, h.progress_high),
            "val": PairDataset(tune, h.levels),
            "test": PairDataset(test, h.levels),
        }

    def _loader(self, name: str, shuffle: bool) -> torch.utils.data.DataLoader:
        size = self.hparams.batch_size if name == "train" else self.hparams.eval_batch_size
        return torch.utils.data.DataLoader(self._datasets[name], batch_size=size, shuffle=shuffle,
                                           collate_fn=collate_pairs, num_workers=self.hparams.num_workers)

    def train_dataloader(self):
        return self._loader("train", True)

    def val_dataloader(self):
        return self._loader("val", False)

    def test_dataloader(self):
        return self._loader("test", False)
