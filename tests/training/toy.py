"""A small real database for the tuning tests: PPCA models of paper_like's squat and stoop (tests/online/helpers),
and (prefix, future) pairs of its demonstrations at the database's rate, what the objective's step runs on.

The names are the former analytic toy's (``ToyDatabase``, ``toy_pair_datasets``, ``toy_system_class``): the
objective is now the predictor's own step, which needs fitted models, not a stand-in.
"""

from __future__ import annotations

import copy
import functools

import torch


@functools.lru_cache(maxsize=1)
def _fitted():
    from tests.online.helpers import paper_like_database

    data, db = paper_like_database("ppca")
    return data, copy.deepcopy(db).double()  # (double() converts in place: not the shared cached one)


def ToyDatabase():  # noqa: N802 (a stand-in for the former class)
    """A fresh copy of the small fitted MotionDatabase (float64)."""
    return copy.deepcopy(_fitted()[1])


def _load(path):
    from torchmotion.models import MotionDatabase

    return MotionDatabase.load(path)


ToyDatabase.load = _load


def toy_pair_datasets(progress_train=None, n: int = 4, rate: float | None = None, seed: int = 0):
    """(train, val) PairDatasets of ``n`` demonstrations per model: random progress for train, 20/50/80 % for val.
    ``rate`` is ignored (the pairs are at the database's rate, as the predictor's step needs)."""
    from torchmotion.training.pairs import PairDataset

    data, db = _fitted()
    g = torch.Generator().manual_seed(seed)
    demos = []
    for k, label in enumerate(db.names):
        pool = data.demonstrations(label=label)
        for i in torch.randperm(len(pool), generator=g)[:n].tolist():
            demos.append((pool[i].values.double(), k, data.rate))
    return PairDataset(demos, progress=progress_train), PairDataset(demos, progress=(0.2, 0.5, 0.8))


def toy_system_class():
    """The TuningSystem (defined lazily: importing Lightning is slow)."""
    global _TOY_SYSTEM
    if _TOY_SYSTEM is None:
        from torchmotion.training.system import TuningSystem

        class ToyTuningSystem(TuningSystem):
            pass

        ToyTuningSystem.__qualname__ = "ToyTuningSystem"
        _TOY_SYSTEM = ToyTuningSystem
        globals()["ToyTuningSystem"] = ToyTuningSystem  # picklable by reference (ddp_spawn)
    return _TOY_SYSTEM


_TOY_SYSTEM = None


def __getattr__(name: str):
    if name == "ToyTuningSystem":  # unpickling in a spawned process (ddp_spawn) looks it up here
        return toy_system_class()
    raise AttributeError(name)
