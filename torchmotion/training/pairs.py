"""(observed prefix, future) pairs cut from labelled demonstrations, and the fold split of the tuning protocol.

A pair is one demonstration cut at a progress point ``p``: the first ``round(p * T)`` samples are what the online
framework has seen since the onset, the rest is the future it must predict. Training draws ``p`` afresh at every
visit; validation and test use fixed points (the study's 20/50/80 %).

Plain PyTorch: the Lightning data module in :mod:`torchmotion.training.datamodule` only wraps these.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from torchmotion.training.objective import Episode

__all__ = ["FoldSplit", "fold_split", "PairDataset", "collate_pairs"]


@dataclass(frozen=True)
class FoldSplit:
    """Subjects of one fold: models learn on ``train``, noise is tuned on ``tune``, scores are on ``test``."""

    train: tuple[str, ...]
    tune: tuple[str, ...]
    test: str


def fold_split(subjects: Sequence[str], fold: int, n_tune: int = 1) -> FoldSplit:
    """The ``fold``-th split: ``test`` = the fold-th subject (sorted), ``tune`` = the next ``n_tune`` (cyclic),
    ``train`` = the others. Every subject is held out once over ``len(subjects)`` folds; no subject is in two roles.

    >>> fold_split(["s1", "s2", "s3", "s4"], fold=3, n_tune=1)
    FoldSplit(train=('s2', 's3'), tune=('s1',), test='s4')
    """
    subjects = sorted(subjects)
    n = len(subjects)
    if n < n_tune + 2:
        raise ValueError(f"the fold protocol needs at least {n_tune + 2} subjects (train, {n_tune} tune, test), "
                         f"got {n}: {subjects}")
    if not 0 <= fold < n:
        raise ValueError(f"fold must be in [0, {n}) for {n} subjects, got {fold}")
    test = subjects[fold]
    tune = tuple(subjects[(fold + 1 + k) % n] for k in range(n_tune))
    train = tuple(s for s in subjects if s != test and s not in tune)
    return FoldSplit(train=train, tune=tune, test=test)


class PairDataset(torch.utils.data.Dataset):
    """Demonstrations served as (prefix, future) pairs.

    Args:
        demos: list of ``(values (T, D), label_index, rate)``, or ``(values, label_index, rate, lead (L, D))`` with
            the samples of the recording just before the labelled onset (for the soft-DTW onset).
        progress: fixed progress points (each demonstration served once per point), or None to draw
            ``p ~ U(low, high)`` at every ``__getitem__``.
        low, high: range of the random progress.
        stride: keep every ``stride``-th sample (both prefix and future) to shorten the unrolled filter.
    """

    def __init__(self, demos: Sequence[tuple[torch.Tensor, int, float]], progress: Sequence[float] | None = None,
                 low: float = 0.15, high: float = 0.85, stride: int = 1) -> None:
        if not demos:
            raise ValueError("PairDataset needs at least one demonstration")
        if not 0.0 < low <= high < 1.0:
            raise ValueError(f"progress range must satisfy 0 < low <= high < 1, got low={low}, high={high}")
        self.demos = list(demos)
        self.progress = None if progress is None else [float(p) for p in progress]
        self.low, self.high, self.stride = low, high, int(stride)

    def __len__(self) -> int:
        return len(self.demos) * (1 if self.progress is None else len(self.progress))

    def __getitem__(self, index: int) -> dict:
        if self.progress is None:
            demo = self.demos[index]
            p = float(torch.empty(()).uniform_(self.low, self.high))
        else:
            demo = self.demos[index // len(self.progress)]
            p = self.progress[index % len(self.progress)]
        values, label, rate = demo[:3]
        T = values.shape[0]
        n = min(max(int(round(p * T)), 2), T - 1)
        times = torch.arange(T, dtype=torch.float64) / rate
        keep = slice(None, None, self.stride)
        item = {"y": values[:n][keep], "t": times[:n][keep], "y_future": values[n:][keep],
                "t_future": times[n:][keep], "label": label, "progress": p}
        if len(demo) > 3:
            lead = demo[3]
            item["lead"] = lead[(lead.shape[0] - 1) % self.stride:: self.stride] if lead.shape[0] else lead
        return item


def collate_pairs(items: Sequence[dict], dtype: torch.dtype = torch.float64) -> Episode:
    """Pad a list of pairs into an :class:`Episode` (masks mark the real samples)."""
    B = len(items)
    D = items[0]["y"].shape[-1]
    T = max(i["y"].shape[0] for i in items)
    F = max(i["y_future"].shape[0] for i in items)
    y = torch.zeros(B, T, D, dtype=dtype)
    t = torch.zeros(B, T, dtype=dtype)
    mask = torch.zeros(B, T, dtype=torch.bool)
    yf = torch.zeros(B, F, D, dtype=dtype)
    tf = torch.zeros(B, F, dtype=dtype)
    fmask = torch.zeros(B, F, dtype=torch.bool)
    for b, item in enumerate(items):
        n, f = item["y"].shape[0], item["y_future"].shape[0]
        y[b, :n], t[b, :n], mask[b, :n] = item["y"], item["t"], True
        yf[b, :f], tf[b, :f], fmask[b, :f] = item["y_future"], item["t_future"], True
        # Padding carries the last real time so phases stay inside [0, 1] where the mask hides them.
        t[b, n:], tf[b, f:] = item["t"][-1], item["t_future"][-1] if f else 0.0
    lead = lead_mask = None
    if all("lead" in i for i in items):
        L = max(i["lead"].shape[0] for i in items)
        lead = torch.zeros(B, L, D, dtype=dtype)
        lead_mask = torch.zeros(B, L, dtype=torch.bool)
        for b, item in enumerate(items):
            n = item["lead"].shape[0]
            if n:  # right-aligned: the last lead sample is just before the onset
                lead[b, L - n:], lead_mask[b, L - n:] = item["lead"], True
    label = torch.tensor([int(i["label"]) for i in items])
    progress = torch.tensor([float(i["progress"]) for i in items], dtype=dtype)
    return Episode(y=y, t=t, mask=mask, y_future=yf, t_future=tf, future_mask=fmask, label=label, progress=progress,
                   lead=lead, lead_mask=lead_mask)
