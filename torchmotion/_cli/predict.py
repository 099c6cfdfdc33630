"""``torchmotion predict``: run the online predictor over a recording, write per-sample outputs (and a plot).

    torchmotion predict --checkpoint checkpoints/paper_ppca.pt --input trial.mot --out trial_pred.csv --plot trial.png

The CSV has one row per sample the predictor ran on: its index and time, ``input_index`` (the recording's sample
at that time), whether it was valid, whether a motion is active (and detected/ended there), the onset sample, the
selected model, per model the phase, phase speed and posterior probability, and per joint the predicted mean and
standard deviation ``--horizon`` seconds ahead.

The predictor runs at the database's rate (its models, speeds and noise are per sample at that rate). A recording
at another rate is resampled to it first, with a notice on stderr: the CSV then has one row per resampled sample
(a 100 Hz recording and a 10 Hz database give a tenth of the rows), ``time`` in the recording's clock and
``input_index`` the nearest input sample; without resampling ``input_index`` equals ``index``. Holding each output
over the input samples in between would invent predictions the predictor never made.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, help="motion-model database file (MotionDatabase.save)")
    parser.add_argument("--input", required=True, help="recording: OpenSim .mot/.sto (time column + joint angles)")
    parser.add_argument("--columns", default=None,
                        help="comma-separated recording columns to use as the database's joints, in its order "
                             "(default: the database's joint names)")
    parser.add_argument("--out", required=True, help="CSV file to write (one row per sample at the database's rate; "
                        "see input_index)")
    parser.add_argument("--plot", default=None, help="optional PNG: recording, onsets, predictions with 2-std bands")
    parser.add_argument("--horizon", type=float, default=None, help="prediction horizon in seconds (default 0.25)")
    parser.add_argument("--onset", default=None, choices=["dtw", "soft_dtw"], help="onset method (default dtw)")
    parser.add_argument("--phase", default=None, choices=["iekf", "mhe"], help="phase method (default iekf)")


def _load(args):
    import torch

    from torchmotion.data import read_mot
    from torchmotion.training.export import load_tuned  # plain torch: no Lightning is imported

    # A file written by `torchmotion export` also carries the tuned online values; a plain database file
    # gives the study's settings.
    database, tuned = load_tuned(args.checkpoint)
    joints = tuple(database.joint_names)
    columns = [c.strip() for c in args.columns.split(",")] if args.columns else list(joints)
    if len(columns) != len(joints):
        raise ValueError(f"--columns names {len(columns)} columns but the database's models use {len(joints)} "
                         f"joints {list(joints)}")
    recording = read_mot(args.input, dtype=torch.float64)
    missing = [c for c in columns if c not in recording.joint_names]
    if missing:
        raise ValueError(f"{args.input}: no column(s) {missing}; columns present: {list(recording.joint_names)} "
                         f"(choose them with --columns)")
    recording = recording.select(columns)
    input_times = recording.times
    if abs(recording.rate - database.rate) > 1e-6 * database.rate:
        n_input = len(recording.times)
        recording = recording.resample(database.rate)
        print(f"torchmotion predict: note: {args.input} is sampled at {recording_rate(input_times):g} Hz, the database "
              f"at {database.rate:g} Hz: the recording is resampled to {database.rate:g} Hz, so {args.out} has one "
              f"row per resampled sample ({len(recording.times)} rows for {n_input} input samples; input_index "
              "gives each row's input sample)", file=sys.stderr)
    return database, recording, tuned, input_times


def recording_rate(times) -> float:
    return float(1.0 / (times[1:] - times[:-1]).median()) if len(times) > 1 else float("nan")


def nearest_index(input_times, times):
    """Index of the input sample nearest each of ``times`` (both increasing)."""
    import torch

    right = torch.searchsorted(input_times, times).clamp(max=len(input_times) - 1)
    left = (right - 1).clamp(min=0)
    closer_left = (times - input_times[left]).abs() <= (input_times[right] - times).abs()
    return torch.where(closer_left, left, right)


def _write_csv(path: Path, names, joints, times, out, input_index) -> None:
    from torchmotion._atomic import atomic_open

    header = ["index", "time", "input_index", "valid", "active", "detected", "ended", "onset", "selected"]
    header += [f"{k}_{n}" for k in ("phase", "speed", "posterior") for n in names]
    header += [f"{k}_{j}" for k in ("mean", "std") for j in joints] + ["nis"]

    def fmt(x: float) -> str:
        return "" if math.isnan(x) else f"{x:.6g}"

    post = out.log_posterior.exp()
    with atomic_open(path, "w") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for t in range(len(times)):
            sel = int(out.selected[t])
            row = [t, f"{float(times[t]):.6f}", int(input_index[t]), int(out.valid_sample[t]), int(out.active[t]), int(out.detected[t]),
                   int(out.ended[t]), int(out.onset[t]), names[sel] if sel >= 0 else ""]
            for field in (out.phase[t], out.speed[t], post[t], out.mean[t], out.std[t]):
                row += [fmt(float(x)) for x in field]
            row.append(fmt(float(out.nis[t])))
            writer.writerow(row)


def _plot(path: Path, recording, out, horizon: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchmotion._atomic import atomic_open

    t = recording.times.numpy()
    D = recording.values.shape[1]
    fig, axes = plt.subplots(D, 1, figsize=(10, 2.6 * D), sharex=True, squeeze=False)
    mean, std = out.mean.numpy(), out.std.numpy()
    for d, ax in enumerate(axes[:, 0]):
        ax.plot(t, recording.values[:, d].numpy(), color="k", lw=1, label="recording")
        ax.plot(t + horizon, mean[:, d], color="C0", lw=1, label=f"prediction {horizon:g} s ahead")
        ax.fill_between(t + horizon, mean[:, d] - 2 * std[:, d], mean[:, d] + 2 * std[:, d], color="C0", alpha=0.2)
        for k in out.detected.nonzero().flatten().tolist():
            ax.axvline(t[int(out.onset[k])], color="C3", ls="--", lw=1)
        ax.set_ylabel(f"{recording.joint_names[d]} (deg)")
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("time (s); dashed: detected onsets")
    fig.tight_layout()
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=100)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    import torch

    from torchmotion._cli import check_output_file
    from torchmotion.cli import CLIError
    from torchmotion.online import MotionPredictor

    check_output_file(args.out)
    if args.plot:
        check_output_file(args.plot, "--plot")
    try:
        database, recording, tuned, input_times = _load(args)
        changes = {k: getattr(args, k) for k in ("horizon", "onset", "phase") if getattr(args, k) is not None}
        config = dataclasses.replace(tuned, **changes)  # command-line flags win over the file's values
        predictor = MotionPredictor(database, config)
        with torch.no_grad():
            out = predictor.run(recording.values[None].to(predictor.tables.prior_mean.dtype))
        out = type(out)(*(x[0] for x in out))
        _write_csv(Path(args.out), predictor.names, recording.joint_names, recording.times, out,
                   nearest_index(input_times, recording.times))
        if args.plot:
            _plot(Path(args.plot), recording, out, config.horizon)
    except (ValueError, FileNotFoundError, OSError) as error:
        raise CLIError(str(error)) from None
    n = int(out.detected.sum())
    print(f"{len(recording.times)} samples at {database.rate:g} Hz, {n} motion onset(s) -> {args.out}"
          + (f", {args.plot}" if args.plot else ""))
    return 0
