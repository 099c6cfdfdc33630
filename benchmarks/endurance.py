"""One hour of a live 100 Hz stream through LiveMotionPredictor: memory and time per step over stream time (issue 18).

The stream is realistic: paper_like recordings of every subject (squats, stoops, lifts to knee and shoulder height;
the database knows squat, stoop and lift_knee, fitted without subject S8, so lift_shoulder is an unknown motion)
concatenated with rests of 2-20 s (the last posture plus postural sway), short NaN dropouts (0.05-1 s, every ~2
minutes) and long NaN gaps (10-30 s, every ~15 minutes). Every ``--every`` minutes of stream time it prints the
resident memory (VmRSS from /proc/self/status), the median and 99th percentile of the time per ``push`` over that
stretch, and what the predictor did (motions detected, ended, timed out; samples skipped). Flat memory means the
same RSS from the first report on (the state is fixed-size ring buffers); the script exits with status 1 when the
RSS of the last report exceeds that of the first by more than ``--max-growth`` MiB (default 8: the first stretch
has seen every code path, so later growth would be a leak, not warm-up).

    .venv/bin/python benchmarks/endurance.py [--minutes 60] [--every 10] [--dtype float32] [--seed 0]
                                            [--max-growth 8]
"""

from __future__ import annotations

import argparse
import array
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.online.helpers import aligned  # noqa: E402
from torchmotion.datasets import paper_like  # noqa: E402
from torchmotion.models import MotionDatabase  # noqa: E402
from torchmotion.online import LiveMotionPredictor, MotionPredictor  # noqa: E402


def rss_mib() -> float:
    """Resident set size of this process (VmRSS, /proc/self/status) in MiB; NaN where /proc is absent."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def database(data, held_out: str = "S8") -> MotionDatabase:
    pairs = {label: aligned([d for d in data.demonstrations(label=label) if d.subject != held_out])
             for label in ("squat", "stoop", "lift_knee")}
    return MotionDatabase.from_aligned(pairs, model="ppca", joint_names=data.joint_names, rate=data.rate, n_latent=5)


def stream(data, n_samples: int, seed: int) -> tuple[torch.Tensor, dict]:
    """``(Y (n_samples, D) float64, counts)``: recordings in random order with rests between them; a NaN dropout
    cuts a recording at a random sample when its time has come (short ones every ~2 min, long ones every ~15 min)."""
    g = torch.Generator().manual_seed(seed)
    rate, recordings = data.rate, data.recordings

    def uniform(lo: float, hi: float) -> float:
        return lo + (hi - lo) * float(torch.rand(1, generator=g))

    gaps = {"short": ((0.05, 1.0), 120.0), "long": ((10.0, 30.0), 900.0)}  # length range (s), mean period (s)
    due = {kind: int(rate * period * uniform(0.5, 1.5)) for kind, (_, period) in gaps.items()}
    parts, n = [], 0
    counts = {"recordings": 0, "short NaN gaps": 0, "long NaN gaps": 0}
    last = recordings[0].values[:1].double()
    while n < n_samples:
        values = recordings[int(torch.randint(len(recordings), (1,), generator=g))].values.double()
        rest_len = int(rate * uniform(2.0, 20.0))
        t = torch.arange(rest_len, dtype=torch.float64)[:, None] / rate
        freq = 0.15 + 0.25 * torch.rand(1, values.shape[1], generator=g, dtype=torch.float64)
        rest = last + 0.6 * torch.sin(2 * torch.pi * freq * t) + 0.5 * torch.randn(rest_len, values.shape[1],
                                                                                  generator=g, dtype=torch.float64)
        parts.append(rest)
        n += rest_len
        for kind, ((lo, hi), period) in gaps.items():
            if n + len(values) >= due[kind]:  # a dropout inside this recording
                cut = int(torch.randint(len(values), (1,), generator=g))
                length = int(rate * uniform(lo, hi))
                parts += [values[:cut], torch.full((length, values.shape[1]), float("nan"), dtype=torch.float64)]
                values, n = values[cut:], n + cut + length
                due[kind] = n + int(rate * period * uniform(0.5, 1.5))
                counts[f"{kind} NaN gaps"] += 1
        parts.append(values)
        n += len(values)
        counts["recordings"] += 1
        last = values[-1:] if len(values) else last
    return torch.cat(parts)[:n_samples], counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="stream time (default one hour)")
    parser.add_argument("--every", type=float, default=10.0, help="minutes of stream time between reports")
    parser.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-growth", type=float, default=8.0,
                        help="MiB the RSS may grow from the first report to the last (default 8)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # as a controller would run it (and a shared machine prefers)
    dtype = getattr(torch, args.dtype)
    data = paper_like(seed=0)
    live = LiveMotionPredictor(MotionPredictor(database(data), dtype=dtype))
    rate = live.predictor.rate
    n_samples, every = int(round(args.minutes * 60 * rate)), max(1, int(round(args.every * 60 * rate)))
    Y, counts = stream(data, n_samples, args.seed)
    Y = Y.to(dtype)
    print(f"stream: {n_samples} samples ({args.minutes:g} min at {rate:g} Hz), {args.dtype}; "
          + ", ".join(f"{v} {k}" for k, v in counts.items()) + f"; models {live.predictor.names}", flush=True)
    print(f"RSS before the first sample: {rss_mib():.1f} MiB", flush=True)
    print(f"{'stream time':>11} {'RSS MiB':>8} {'median ms':>9} {'p99 ms':>7} {'detected':>8} {'ended':>5} "
          f"{'timed out':>9} {'skipped':>8} {'active %':>8} {'wall s':>7}", flush=True)
    # the step times of a stretch in a preallocated buffer: a growing list of floats would itself show in the RSS
    times = array.array("d", bytes(8 * min(every, n_samples)))
    n_times = 0
    tally = dict.fromkeys(("detected", "ended", "timed_out", "skipped", "active"), 0)
    reports: list[float] = []
    wall0 = time.perf_counter()
    clock = time.perf_counter
    for i in range(n_samples):
        t0 = clock()
        out = live.push(Y[i])
        times[n_times] = clock() - t0
        n_times += 1
        tally["detected"] += bool(out.detected)
        tally["ended"] += bool(out.ended)
        tally["timed_out"] += bool(out.timed_out)
        tally["skipped"] += not bool(out.valid_sample)
        tally["active"] += bool(out.active)
        if (i + 1) % every == 0 or i + 1 == n_samples:
            ms = sorted(t * 1e3 for t in times[:n_times])
            p99 = ms[min(len(ms) - 1, int(0.99 * len(ms)))]
            minutes = (i + 1) / rate / 60
            reports.append(rss_mib())
            print(f"{minutes:>7.2f} min {reports[-1]:>8.1f} {statistics.median(ms):>9.3f} {p99:>7.3f} "
                  f"{tally['detected']:>8} {tally['ended']:>5} {tally['timed_out']:>9} {tally['skipped']:>8} "
                  f"{100 * tally['active'] / n_times:>8.1f} {clock() - wall0:>7.0f}", flush=True)
            n_times = 0
            tally = dict.fromkeys(tally, 0)
    growth = reports[-1] - reports[0]
    if len(reports) < 2:
        print("RSS: one report only, no growth to judge (give --every shorter than --minutes)")
        return 0
    if growth != growth:  # NaN: no /proc
        print("RSS: not measurable here (/proc/self/status absent)")
        return 0
    verdict = "flat" if growth <= args.max_growth else "GROWING"
    print(f"RSS {verdict}: {reports[0]:.1f} MiB at the first report, {reports[-1]:.1f} MiB at the last "
          f"({growth:+.1f} MiB; bound {args.max_growth:g} MiB), max {max(reports):.1f} MiB", flush=True)
    return 0 if growth <= args.max_growth else 1


if __name__ == "__main__":
    sys.exit(main())
