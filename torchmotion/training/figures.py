"""Figures of the tuning: predictions with bands (logged to TensorBoard), and curves read from event files."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch

from torchmotion.training.objective import Episode, EpisodeResult

__all__ = ["prediction_figure", "reliability_figure", "read_scalars", "plot_scalars"]


def prediction_figure(batch: Episode, result: EpisodeResult, names: Sequence[str], joint_names: Sequence[str] = (),
                      count: int = 3):
    """Per episode (rows) and joint (columns): observed prefix, true future, the selected model's mean +- 2 std.

    ``names`` are the motions of the database, ``joint_names`` its joints (default ``joint 0``, ...).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    count = min(count, batch.y.shape[0])
    D = batch.y.shape[-1]
    joints = list(joint_names) if len(joint_names) == D else [f"joint {d}" for d in range(D)]
    fig, axes = plt.subplots(count, D, figsize=(4 * D, 2.4 * count + 0.7), squeeze=False, layout="constrained")
    selected = result.log_posterior.argmax(-1)
    posterior = result.log_posterior.detach().exp()
    for i in range(count):
        m, f = batch.mask[i], batch.future_mask[i]
        t, tf = batch.t[i, m], batch.t_future[i, f]
        mean, std = result.mean[i, f].detach(), result.std[i, f].detach()
        label, chosen = names[int(batch.label[i])], names[int(selected[i])]
        right = "" if chosen == label else " (wrong)"
        for d in range(D):
            ax = axes[i, d]
            ax.plot(t, batch.y[i, m, d], "k-", lw=1.2)
            ax.plot(tf, batch.y_future[i, f, d], "k--", lw=1.0)
            ax.plot(tf, mean[:, d], "C0-", lw=1.2)
            ax.fill_between(tf.numpy(), (mean[:, d] - 2 * std[:, d]).numpy(), (mean[:, d] + 2 * std[:, d]).numpy(),
                            color="C0", alpha=0.25, lw=0)
            ax.set_title(f"{label} observed to {100 * float(batch.progress[i]):.0f} %: selected {chosen}{right}, "
                         f"p = {float(posterior[i, selected[i]]):.2f}", fontsize=8)
            ax.set_ylabel(f"{joints[d]} (deg)", fontsize=8)
            ax.tick_params(labelsize=7)
            if i == count - 1:
                ax.set_xlabel("time since the onset (s)", fontsize=8)
    handles = [Line2D([], [], color="k", lw=1.2, label="observed prefix"),
               Line2D([], [], color="k", ls="--", lw=1.0, label="true future"),
               Line2D([], [], color="C0", lw=1.2, label="predicted mean of the selected model"),
               Patch(color="C0", alpha=0.25, label="±2 std band")]
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=7, frameon=False)
    return fig


def reliability_figure(scores: dict[str, float], levels: Sequence[float] = (0.2, 0.5, 0.8)):
    """Coverage of the forecast's central bands against their nominal level, one line per progress level (and all
    pairs), from :meth:`~torchmotion.training.scoring.LevelScores.compute`'s ``coverage_<q>[_<level>]`` values;
    None when the scores hold no coverage (no true futures were given)."""
    from torchmotion.evaluation.metrics import NOMINAL
    from torchmotion.training.scoring import level_name

    lines = [("all pairs", "")] + [(f"{level_name(level)} % progress", f"_{level_name(level)}") for level in levels]
    lines = [(label, suffix) for label, suffix in lines if f"coverage_{round(100 * NOMINAL[0])}{suffix}" in scores]
    if not lines:
        return None
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    x = [100 * q for q in NOMINAL]
    fig, ax = plt.subplots(figsize=(4.2, 4), layout="constrained")
    ax.plot([0, 100], [0, 100], color="0.6", lw=0.8, ls=":", label="perfect calibration")
    for i, (label, suffix) in enumerate(lines):
        y = [100 * scores[f"coverage_{round(100 * q)}{suffix}"] for q in NOMINAL]
        ax.plot(x, y, marker="o", ms=4, lw=1.5 if suffix else 2.2, color="k" if not suffix else f"C{i - 1}",
                label=label)
    ax.set(xlim=(40, 100), ylim=(0, 100), xlabel="nominal level of the central band (%)",
           ylabel="share of the true future inside it (%)", title="reliability of the forecast's bands")
    ax.legend(fontsize=7, loc="upper left")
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
