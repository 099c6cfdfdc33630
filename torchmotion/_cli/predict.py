"""``torchmotion predict``: run the online predictor over a recording, write per-sample outputs (and a plot).

    torchmotion predict --checkpoint checkpoints/paper_ppca.pt --input trial.mot --out trial_pred.csv --plot trial.png

The CSV has one row per sample the predictor ran on: its index and time, ``input_index`` (the recording's sample
at that time), whether it was valid, whether a motion is active (and detected/ended there), the onset sample, the
selected model, per model the phase, phase speed and posterior probability, and per joint the predicted mean and
standard deviation ``--online.horizon`` seconds ahead
(every OnlineConfig field is an option, ``--online.onset soft_dtw``, ``--online.phase mhe``; the tuned values of
an exported checkpoint are the defaults; ``--print_config`` prints them).
With ``--out x.sto`` (or ``.mot``) the predicted poses are written as OpenSim storage instead (see
:func:`_write_sto`), to load beside the recording in OpenSim.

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
    parser.add_argument("--out", required=True,
                        help="file to write, one row per sample at the database's rate (see input_index): .csv "
                             "(every output) or .sto/.mot (OpenSim storage of the predicted poses, time shifted by "
                             "the horizon, with std and posterior columns)")
    parser.add_argument("--plot", default=None, help="optional PNG: recording, onsets, predictions with 2-std bands "
                        "coloured by the selected model, and each model's posterior log-odds")
    parser.add_argument("--config", default=None,
                        help="YAML config (evaluation format, e.g. configs/cmu.yaml): its online block is used")


#: the online settings are options: --online.horizon 0.5, --online.onset soft_dtw, --online.phase mhe...
CONFIG_KEYS = ("online",)
CONFIG_EXAMPLE = "--online.horizon 0.5 --online.phase mhe"


def base_config(args: argparse.Namespace) -> dict:
    """The online values: --config's online block, then the tuned values of an exported --checkpoint."""
    import dataclasses

    from torchmotion.evaluation.config import load_config
    from torchmotion.online import OnlineConfig

    cfg = load_config(args.config) if args.config else {"online": {}, "_path": None}
    online = dict(cfg.get("online") or {})
    if args.checkpoint and Path(args.checkpoint).is_file():
        from torchmotion.training.export import load_tuned  # plain torch: no Lightning is imported

        _, tuned = load_tuned(args.checkpoint)
        defaults = OnlineConfig()
        online.update({f.name: getattr(tuned, f.name) for f in dataclasses.fields(OnlineConfig)
                       if getattr(tuned, f.name) != getattr(defaults, f.name)})
    return {"online": online, "_path": cfg["_path"]}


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


def _write_sto(path: Path, names, joints, times, recording, out, horizon: float) -> None:
    """OpenSim storage of the predicted poses, to play beside the recording (``inDegrees=yes``).

    Row ``k`` is the pose predicted for ``times[k] + horizon`` from the samples up to ``times[k]``: its time
    column is ``times[k] + horizon``. Each joint column is the selected model's predicted mean inside a motion
    and, while no motion is active, the last observed angle (the predictor's best guess then: holding still),
    so every cell is a finite number as OpenSim expects. ``<joint>_std`` is the predicted std (0 while idle),
    ``active`` is 1 inside a motion, ``posterior_<model>`` the posterior probability of each model (0 where
    the predictor has none).
    """
    import torch

    from torchmotion.data import Recording, write_mot

    active = out.active.to(torch.bool)
    observed = recording.values.to(out.mean.dtype)
    mean = torch.where(active[:, None] & torch.isfinite(out.mean), out.mean, observed)
    std = torch.where(active[:, None] & torch.isfinite(out.std), out.std, torch.zeros_like(out.std))
    posterior = torch.nan_to_num(out.log_posterior.exp(), nan=0.0)
    columns = [*joints, *(f"{j}_std" for j in joints), "active", *(f"posterior_{n}" for n in names)]
    values = torch.cat([mean, std, active[:, None].to(mean.dtype), posterior.to(mean.dtype)], dim=1)
    table = Recording(times=times.to(torch.float64) + horizon, values=values.double(), joint_names=tuple(columns),
                      rate=recording.rate, trial=f"{recording.trial or path.stem} predicted {horizon:g} s ahead")
    write_mot(path, table)


def _log_odds(log_posterior):
    """log p / (1 - p) per model, computed from log p without forming 1 - p (p = 1 - 1e-114 stays finite)."""
    import torch

    M = log_posterior.shape[-1]
    others = torch.stack([torch.logsumexp(log_posterior[..., [j for j in range(M) if j != m]], -1)
                          for m in range(M)], -1) if M > 1 else torch.full_like(log_posterior, float("-inf"))
    return log_posterior - others


def _plot(path: Path, recording, out, horizon: float, names=()) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from torchmotion._atomic import atomic_open

    t = recording.times.numpy()
    D = recording.values.shape[1]
    names = list(names) or [f"model {m}" for m in range(out.log_posterior.shape[-1])]
    fig, axes = plt.subplots(D + 1, 1, figsize=(10, 2.4 * (D + 1) + 0.6), sharex=True, squeeze=False,
                             layout="constrained")
    mean, std, selected = out.mean.numpy(), out.std.numpy(), out.selected.numpy()
    onsets = [t[int(out.onset[k])] for k in out.detected.nonzero().flatten().tolist()]
    colours = {m: f"C{m % 10}" for m in range(len(names))}
    for d, ax in enumerate(axes[:D, 0]):
        ax.plot(t, recording.values[:, d].numpy(), color="k", lw=1)
        for m in range(len(names)):
            # the prediction drawn in the colour of the model selected when it was made (gaps: idle or other model)
            chosen = selected == m
            if not chosen.any():
                continue
            mu = np.where(chosen, mean[:, d], np.nan)
            sd = np.where(chosen, std[:, d], np.nan)
            ax.plot(t + horizon, mu, color=colours[m], lw=1)
            ax.fill_between(t + horizon, mu - 2 * sd, mu + 2 * sd, color=colours[m], alpha=0.2, lw=0)
        for onset in onsets:
            ax.axvline(onset, color="C3", ls="--", lw=1)
        ax.set_ylabel(f"{recording.joint_names[d]} (deg)")
    ax = axes[D, 0]
    clip = 20.0
    log_odds = np.clip(_log_odds(out.log_posterior.double()).numpy(), -clip, clip)
    for m, name in enumerate(names):
        ax.plot(t, log_odds[:, m], color=colours[m], lw=1, label=f"{name}")
    for onset in onsets:
        ax.axvline(onset, color="C3", ls="--", lw=1)
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set_ylim(-clip - 1, clip + 1)
    ax.set_ylabel(f"posterior log-odds\nlog p/(1-p), clipped at ±{clip:g}\n(0: p = 0.5; blank: idle)", fontsize=8)
    ax.set_xlabel("time in the recording (s)")
    used = [m for m in range(len(names)) if (selected == m).any()]
    handles = [Line2D([], [], color="k", lw=1, label="recording")]
    handles += [Line2D([], [], color=colours[m], lw=1, label=f"prediction {horizon:g} s ahead, {names[m]} selected")
                for m in used]
    handles += [Patch(color="0.5", alpha=0.3, label="±2 std band of the prediction"),
                Line2D([], [], color="C3", ls="--", lw=1, label="detected onset")]
    ax.legend(title="log-odds of", fontsize=7, title_fontsize=7, loc="upper right", ncol=len(names))
    fig.legend(handles=handles, loc="outside upper center", ncol=3, fontsize=8, frameon=False)
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=100)
    plt.close(fig)


def check_outputs(args: argparse.Namespace) -> None:
    from torchmotion._cli import check_output_file

    if args.out is not None:
        check_output_file(args.out)
    if args.plot:
        check_output_file(args.plot, "--plot")


def run(args: argparse.Namespace) -> int:
    import torch

    from torchmotion._progress import Stopwatch
    from torchmotion.cli import CLIError
    from torchmotion.online import MotionPredictor, OnlineConfig

    clock = Stopwatch()
    try:  # (--out and --plot were checked by cli.py before anything was read: check_outputs)
        database, recording, _, input_times = _load(args)
        # the tuned values of the file are in args.cfg already, under the command line's --online.* values
        config = OnlineConfig(**args.cfg["online"])
        predictor = MotionPredictor(database, config)
        like = predictor.tables.prior_mean  # the recording goes to the predictor's device and dtype, the outputs
        with torch.no_grad():                # come back to the host once, for the writers
            out = predictor.run(recording.values[None].to(device=like.device, dtype=like.dtype))
        out = type(out)(*(x[0].cpu() for x in out))
        if Path(args.out).suffix.lower() in (".sto", ".mot"):
            _write_sto(Path(args.out), predictor.names, recording.joint_names, recording.times, recording, out,
                       config.horizon)
        else:
            _write_csv(Path(args.out), predictor.names, recording.joint_names, recording.times, out,
                       nearest_index(input_times, recording.times))
        if args.plot:
            _plot(Path(args.plot), recording, out, config.horizon, predictor.names)
    except (ValueError, FileNotFoundError, OSError) as error:
        raise CLIError(str(error)) from None
    n = int(out.detected.sum())
    print(f"{len(recording.times)} samples at {database.rate:g} Hz, {n} motion onset(s) -> {args.out}"
          + (f", {args.plot}" if args.plot else "") + f" in {clock}")
    return 0
