"""Figures of the tuning: predictions with bands (logged to TensorBoard), and curves read from event files."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch

from torchmotion.training.objective import Episode, EpisodeResult

__all__ = ["prediction_figure", "read_scalars", "plot_scalars"]


def prediction_figure(batch: Episode, result: EpisodeResult, names: Sequence[str], count: int = 3):
    """Observed prefix, true future and the selected model's predicted mean +- 2 std, first joint of each episode."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    count = min(count, batch.y.shape[0])
    D = batch.y.shape[-1]
    fig, axes = plt.subplots(count, D, figsize=(4 * D, 2.4 * count), squeeze=False)
    selected = result.log_posterior.argmax(-1)
    for i in range(count):
        m, f = batch.mask[i], batch.future_mask[i]
        t, tf = batch.t[i, m], batch.t_future[i, f]
        mean, std = result.mean[i, f].detach(), result.std[i, f].detach()
        for d in range(D):
            ax = axes[i, d]
            ax.plot(t, batch.y[i, m, d], "k-", lw=1.2, label="observed")
            ax.plot(tf, batch.y_future[i, f, d], "k--", lw=1.0, label="true future")
            ax.plot(tf, mean[:, d], "C0-", lw=1.2, label=f"predicted ({names[int(selected[i])]})")
            ax.fill_between(tf.numpy(), (mean[:, d] - 2 * std[:, d]).numpy(), (mean[:, d] + 2 * std[:, d]).numpy(),
                            color="C0", alpha=0.25, lw=0)
            ax.set_title(f"{names[int(batch.label[i])]} at {100 * float(batch.progress[i]):.0f} %, joint {d}",
                         fontsize=8)
            ax.tick_params(labelsize=7)
    axes[0, 0].legend(fontsize=6)
    fig.tight_layout()
    return fig


def read_scalars(log_dir: str | Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar in the TensorBoard event files under ``log_dir``: ``{tag: [(step, value), ...]}``."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted(Path(log_dir).rglob("events.out.tfevents.*"))
    if not files:
        raise FileNotFoundError(f"no TensorBoard event files under {log_dir}")
    out: dict[str, list[tuple[int, float]]] = {}
    for file in files:
        acc = EventAccumulator(str(file), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            out.setdefault(tag, []).extend((e.step, e.value) for e in acc.Scalars(tag))
    return {tag: sorted(v) for tag, v in out.items()}


def plot_scalars(scalars: dict[str, list[tuple[int, float]]], tags: Sequence[str], path: str | Path,
                 title: str = "") -> Path:
    """Curves of ``tags`` against the step, one panel each, written to a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    tags = [t for t in tags if t in scalars]
    cols = min(3, max(len(tags), 1))
    rows = (len(tags) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.6 * rows), squeeze=False)
    for ax, tag in zip(axes.flat, tags):
        steps, values = zip(*scalars[tag])
        ax.plot(steps, values, "-o", ms=2)
        ax.set_title(tag, fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(tags):]:
        ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path
