"""The realism table of issue 14: the real OpenCap squats beside ``paper_like``, measured the same way.

Every statistic is defined in :mod:`torchmotion.datasets.realism` (and tested there on constructed signals):
repetition-to-repetition spread within one subject and pooled across subjects (time-normalised repetitions, std
over repetitions at each phase, averaged over the motion), arm-elevation peaks, white noise, sway in the rests,
rests between repetitions, onset abruptness (mean hip velocity over the first 50 ms in units of the hip velocity's
std over the repetition) and the duration CV. The real repetitions are found by the visible-motion rule
(:func:`~torchmotion.datasets.realism.find_repetitions`); paper_like's are its labelled segments (the rule's onset
lag behind the label is printed too).

    python benchmarks/dataset_realism.py [--seed 0] [--figure reports/paper/fig_data_realism.png]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from torchmotion.datasets import default_root, opencap_expert1, paper_like
from torchmotion.datasets import realism as R

JOINTS = ("arm_flex_r", "hip_flexion_r")


def real_trials(root):
    """(values, repetitions, subject) of squats1 + squatsAsym1, or None where the files are absent."""
    folder = Path(root) / "opencap-expert1"
    if not (folder / "squats1.mot").exists():
        return None
    data = opencap_expert1(root, columns=JOINTS)
    out = []
    for r in data.recordings:
        if r.meta["label"] == "squat":
            v = r.values.double().numpy()
            out.append((v, R.find_repetitions(v[:, 1], r.rate), r.subject))
    return out


def synthetic_trials(data, label):
    return [(r.values.double().numpy(), [(s.start, s.end) for s in r.segments], r.subject)
            for r in data.recordings if r.segments and r.segments[0].label == label]


def onset_lags(trials, rate):
    """Samples from each labelled onset to where the visible-motion rule starts the same repetition."""
    lags = []
    for values, labelled, _ in trials:
        found = R.find_repetitions(values[:, 1], rate)
        for start, end in labelled:
            match = [s for s, e in found if s < end and e > start]
            if match:
                lags.append(match[0] - start)
    return np.asarray(lags)


def fmt_pair(x, digits=1):
    return f"{x[0]:.{digits}f} / {x[1]:.{digits}f}"


def fmt_range(x, digits=2):
    return f"{np.min(x):.{digits}f}-{np.max(x):.{digits}f} (median {np.median(x):.{digits}f})" if len(x) else "-"


def rows(t, lags=None):
    out = {
        "repetitions (subjects)": f"{t['repetitions']} ({t['subjects']})",
        "spread within a subject, arm / hip (deg)": fmt_pair(t["within"]),
        "spread across subjects (pooled), arm / hip": fmt_pair(t["across"]) if t["subjects"] > 1 else "- (one subject)",
        "across / within, arm / hip": fmt_pair(t["across"] / t["within"], 2) if t["subjects"] > 1 else "-",
        "arm elevation peak (deg): mean ± std in a subject": f"{t['arm_peak_mean']:.1f} ± {t['arm_peak_std']:.1f}",
        "arm elevation peak: std pooled": f"{t['arm_peak_std_pooled']:.1f}",
        "white noise, arm / hip (deg)": fmt_pair(t["white_noise"], 3),
        "sway: std in 0.25 s of rest, arm / hip (deg)": fmt_pair(t["sway"], 2),
        "rest between repetitions (s)": fmt_range(t["rests"]),
        "onset abruptness (hip, first 50 ms)": f"{np.median(t['abruptness']):.2f} [{np.percentile(t['abruptness'], 10):.2f}, {np.percentile(t['abruptness'], 90):.2f}]",
        "visible-motion onset after the label (samples)": "-" if lags is None else f"median {np.median(lags):.0f}, max {lags.max():.0f}",
        "duration (s)": f"{t['durations'].mean():.2f} ± {t['durations'].std():.2f}",
        "duration CV": f"{t['duration_cv']:.3f}",
    }
    return out


def draw(data, real, path, subjects=("S1", "S2", "S3", "S4", "S5")) -> None:
    """Real squat repetitions beside paper_like squats and stoops of several subjects, time-normalised: per
    subject the mean and a +-1 std band over its repetitions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    phase = np.linspace(0, 100, 101)
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.2), sharex=True, sharey="row")
    names = ("arm elevation, arm_flex_r (deg)", "hip flexion, hip_flexion_r (deg)")
    colours = plt.get_cmap("tab10")
    if real is not None:
        reps = R.time_normalise([v[s:e] for v, spans, _ in real for s, e in spans])
        for j in range(2):
            ax = axes[j, 0]
            for k, rep in enumerate(reps):
                ax.plot(phase, rep[:, j], color="0.6", lw=0.8, label="one repetition" if k == 0 else None)
            m, sd = reps.mean(0)[:, j], reps.std(0)[:, j]
            ax.fill_between(phase, m - sd, m + sd, color="k", alpha=0.15, label="mean ± 1 std")
            ax.plot(phase, m, color="k", lw=2.2, label=f"mean of {len(reps)} repetitions")
    axes[0, 0].set_title("real: opencap-expert1 squats1 + squatsAsym1\n(one subject, repetitions by the visible-motion rule)",
                         fontsize=10)
    for c, label in ((1, "squat"), (2, "stoop")):
        demos = data.demonstrations(label=label)
        pooled = R.time_normalise([d.values.double().numpy() for d in demos])
        for i, subject in enumerate(subjects):
            mine = R.time_normalise([d.values.double().numpy() for d in demos if d.subject == subject])
            for j in range(2):
                m, sd = mine.mean(0)[:, j], mine.std(0)[:, j]
                axes[j, c].fill_between(phase, m - sd, m + sd, color=colours(i), alpha=0.15)
                axes[j, c].plot(phase, m, color=colours(i), lw=1.6, label=f"{subject}: mean ± 1 std ({len(mine)})")
        for j in range(2):
            axes[j, c].plot(phase, pooled.mean(0)[:, j], color="k", lw=2.2, ls="--",
                            label=f"all 8 subjects: mean ({len(pooled)})")
        axes[0, c].set_title(f"paper_like {label}, seed {data.meta['seed']}\n(labelled demonstrations, {len(subjects)} of 8 subjects)",
                             fontsize=10)
    for j in range(2):
        axes[j, 0].set_ylabel(names[j])
        for ax in axes[j]:
            ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("motion progress, time-normalised (%)")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[0, 1].legend(fontsize=7.5, loc="upper right")
    fig.suptitle("paper_like against the real squats: repetition-to-repetition spread within and across subjects", fontsize=12)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--figure", default=None, help="also draw the realism figure to this PNG")
    args = parser.parse_args()
    start = time.perf_counter()
    data = paper_like(seed=args.seed)
    rate = data.rate
    columns = {}
    real = real_trials(default_root())
    if real is not None:
        columns["real squats1 + squatsAsym1"] = rows(R.summarise(real, rate))
    else:
        print(f"(no real recordings at {default_root()}: paper_like only)")
    for label in ("squat", "stoop"):
        trials = synthetic_trials(data, label)
        columns[f"paper_like {label} (seed {args.seed})"] = rows(R.summarise(trials, rate), onset_lags(trials, rate))
    demos = data.demonstrations(label="squat") + data.demonstrations(label="stoop")
    speeds = np.array([d.speed for d in demos])
    names = list(columns)
    keys = list(columns[names[0]])
    print("| statistic | " + " | ".join(names) + " |")
    print("|---" * (len(names) + 1) + "|")
    for key in keys:
        print(f"| {key} | " + " | ".join(columns[n][key] for n in names) + " |")
    print(f"\npaper_like squat + stoop: phase-speed variance {np.var(speeds, ddof=1):.7f} (study 0.0038691), "
          f"counts {data.counts()}; {time.perf_counter() - start:.1f} s")
    if args.figure:
        draw(data, real, args.figure)
        print(f"wrote {args.figure}")


if __name__ == "__main__":
    main()
