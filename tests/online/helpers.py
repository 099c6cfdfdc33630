"""Small databases for the online tests: PPCA/ProMP fitted on paper-like demos aligned by their true phase."""

from __future__ import annotations

import functools

import numpy as np
import torch


def aligned(demos, n_grid: int = 101) -> tuple[torch.Tensor, torch.Tensor]:
    """Resample each demonstration onto ``n_grid`` phases using its true phase (synthetic data only)."""
    grid = np.linspace(0.0, 1.0, n_grid)
    out = []
    for d in demos:
        phase = d.phase.double().numpy()
        vals = d.values.double().numpy()
        out.append(np.stack([np.interp(grid, phase, vals[:, j]) for j in range(vals.shape[1])], -1))
    durations = torch.tensor([d.duration for d in demos], dtype=torch.float64)
    return torch.tensor(np.stack(out)), durations


@functools.lru_cache(maxsize=4)
def paper_like_database(kind: str = "ppca", labels: tuple[str, ...] = ("squat", "stoop"), exclude: str | None = None):
    """``(dataset, database)``: a MotionDatabase with one model per label fitted on all subjects but ``exclude``."""
    from torchmotion.datasets import paper_like
    from torchmotion.models import MotionDatabase

    data = paper_like(seed=0)
    aligned_data = {}
    for label in labels:
        demos = [d for d in data.demonstrations(label=label) if d.subject != exclude]
        aligned_data[label] = aligned(demos)
    options = {"n_latent": 5} if kind == "ppca" else {"n_basis": 10}
    db = MotionDatabase.from_aligned(aligned_data, model=kind, joint_names=data.joint_names, rate=data.rate, **options)
    return data, db


def motion_recordings(data, labels=("squat", "stoop")):
    return [r for r in data.recordings if r.segments and all(s.label in labels for s in r.segments)]
