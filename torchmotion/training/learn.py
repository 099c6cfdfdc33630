"""Learning a motion-model database from a dataset: format the demonstrations, then fit (closed form or EM).

No optimiser runs here: :func:`torchmotion.align.align_demos` puts each motion's demonstrations on a common
phase axis, and :meth:`torchmotion.models.MotionDatabase.from_aligned` fits one PPCA or ProMP per motion.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from torchmotion._progress import Stopwatch, log, progress

__all__ = ["load_dataset", "learn_database"]


def load_dataset(name: str = "paper_like", root: str | None = None, options: dict | None = None,
                 joints: Sequence[str] | None = None):
    """A :class:`torchmotion.data.MotionDataset` by registry name, with ``joints`` selected (None = all)."""
    from torchmotion import datasets

    options = dict(options or {})
    try:
        if name == "paper_like":
            data = datasets.paper_like(**options)
        else:
            data = datasets.load(name, root=root, **options)
    except TypeError as error:
        raise ValueError(f"dataset {name!r} rejected the options {options}: {error}") from None
    return data.select(list(joints)) if joints else data


def learn_database(data, labels: Sequence[str] | None = None, subjects: Sequence[str] | None = None,
                   model: str = "ppca", model_options: dict | None = None, align: str = "linear",
                   n_samples: int = 100, max_demos: int | None = None):
    """One model per label, learned on the demonstrations of ``subjects`` (None = all).

    Args:
        data: a MotionDataset.
        labels: motions to learn (None = every label present); the database keeps this order.
        subjects: whose demonstrations to use (the fold protocol's training subjects).
        model: ``"ppca"`` or ``"promp"``.
        model_options: constructor options of the model (``n_latent``, ``n_basis``, ``method``...).
        align: :func:`~torchmotion.align.align_demos` method (``"ltw_nlaaf"``, ``"dba"``, ``"linear"``).
        n_samples: phase grid size ``N``.
        max_demos: at most this many demonstrations per label (first ones; for quick runs and tests).

    Returns:
        A :class:`torchmotion.models.MotionDatabase`.
    """
    from torchmotion.align import align_demos
    from torchmotion.models import MotionDatabase

    by_label = data.by_label(subjects)
    labels = list(labels) if labels else sorted(by_label)
    missing = [label for label in labels if len(by_label.get(label, [])) < 2]
    if missing:
        raise ValueError(f"dataset {data.name!r}: fewer than 2 demonstrations of {missing} for subjects "
                         f"{list(subjects) if subjects else 'all'}; labels present: {sorted(by_label)}")
    aligned = {}
    bar = progress(labels, desc=f"align ({align})", unit="motion")
    for label in bar:
        demos = by_label[label][:max_demos] if max_demos else by_label[label]
        bar.set_postfix_str(f"{label}: {len(demos)} demonstrations")
        clock = Stopwatch()
        result = align_demos([d.values.to(torch.float64) for d in demos], data.rate, method=align,
                             n_samples=n_samples)
        aligned[label] = (result.values, result.durations)
        log.info("aligned %d %s demonstrations (%s, %d phase samples) in %s", len(demos), label, align, n_samples, clock)
    clock = Stopwatch()
    database = MotionDatabase.from_aligned(aligned, model=model, joint_names=tuple(data.joint_names), rate=data.rate,
                                           **dict(model_options or {}))
    log.info("fitted %s models of %s in %s", model, ", ".join(labels), clock)
    return database
