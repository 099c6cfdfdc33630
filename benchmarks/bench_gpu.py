"""The online step on one GPU for 1 / 1,000 / 10,000 / 100,000 streams, with its host syncs (issue 20, GPU-ready
step; target: 100,000 streams <= 10 ms per step).

Database of 3 PPCA models (paper-like squat, stoop, lift_knee; D = 2 joints), as ``bench_online.py``. Every stream
rests 60-69 samples, plays one of the models at one of 7 speeds (0.8-1.25 times its pace) with 0.3 deg noise, and
rests again. For each batch the script prints the median and 90th percentile of the time of one ``step`` (under
``inference_mode``, the device synchronised before and after: the time until the outputs exist) over the steps
inside motions (at least 90 % of the streams active), the same for the idle steps (none active), and the host syncs
per step inside motions counted by ``benchmarks/_syncs.py`` (each one a stall of the host until the GPU's queue
drains). Under 3 minutes on one GPU: a batch stops after ``--steps`` timed steps inside motions or 40 s.

    .venv/bin/python benchmarks/bench_gpu.py [--device cuda | --device cpu --smoke] [--dtype float32]

Without a CUDA device it says so and runs the CPU smoke (1 and 100 streams, a few steps): that the script runs,
not a timing.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._machine import machine_header  # noqa: E402
from benchmarks._syncs import SyncCounter  # noqa: E402
from benchmarks.bench_online import database  # noqa: E402
from torchmotion.online import MotionPredictor, OnlineConfig  # noqa: E402

SIZES = (1, 1_000, 10_000, 100_000)
SMOKE_SIZES = (1, 100)
SPEEDS = tuple(0.8 + 0.45 * k / 6 for k in range(7))
REST = 60


def templates(db, length: int) -> torch.Tensor:
    """``(3 * 7 * 10, length, D)``: each model's mean at each speed after ``REST + 0..9`` samples of rest, then
    held at its last pose (the streams are drawn from these, plus noise)."""
    out = []
    for name in db.names[:3]:
        model = db[name]
        for speed in SPEEDS:
            n = int(round(float(model.duration) / speed * model.rate))
            mean = model.mean(torch.linspace(0, 1, n + 1, dtype=model.prior_mean.dtype))
            for extra in range(10):
                Y = torch.cat([mean[:1].expand(REST + extra, -1), mean])
                out.append(torch.cat([Y, Y[-1:].expand(max(0, length - len(Y)), -1)])[:length])
    return torch.stack(out)


def streams(db, B: int, length: int, device: torch.device, seed: int = 0) -> torch.Tensor:
    """``(B, length, D)`` on ``device``: stream ``b`` is template ``b mod 210`` plus 0.3 deg white noise."""
    base = templates(db, length).to(device)
    g = torch.Generator(device=device).manual_seed(seed)
    index = torch.arange(B, device=device) % base.shape[0]
    Y = base[index]
    return Y + 0.3 * torch.randn(Y.shape, generator=g, device=device, dtype=Y.dtype)


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def bench(pred, db, B: int, device: torch.device, n_motion: int, n_syncs: int, budget_s: float) -> dict:
    """Time the steps of ``B`` streams (see the module's docstring); returns the figures of one row."""
    cuda = device.type == "cuda"

    def sync():
        if cuda:
            torch.cuda.synchronize(device)

    longest = max(int(round(float(db[n].duration) / SPEEDS[0] * db.rate)) for n in db.names[:3])
    length = REST + 10 + longest + 20
    Y = streams(db, B, length, device)
    if cuda:
        torch.cuda.reset_peak_memory_stats(device)
    motion, idle, active_share, syncs = [], [], [], []
    counter = SyncCounter(sites=False)
    start = time.perf_counter()
    with torch.inference_mode():
        state = pred.initial_state(B)
        for _ in range(3):  # warm-up: the allocator's first blocks of this batch size, kernels loaded
            pred.step(Y[:, 0], state)
        for t in range(length):
            share = float(state.active.sum()) / B  # (read before the timed region)
            sync()
            t0 = time.perf_counter()
            _, new = pred.step(Y[:, t], state)
            sync()
            dt = time.perf_counter() - t0
            if share >= 0.9 and len(motion) >= n_motion:  # timed enough: count the syncs of a few steps
                counter.reset()
                with counter:
                    pred.step(Y[:, t], state)
                syncs.append(counter.count)
            elif share >= 0.9:
                motion.append(dt)
                active_share.append(share)
            elif share == 0.0:
                idle.append(dt)
            state = new
            if len(syncs) >= n_syncs or time.perf_counter() - start > budget_s:
                break
    return {"B": B, "motion": motion, "idle": idle, "syncs": syncs, "share": active_share,
            "peak": torch.cuda.max_memory_allocated(device) if cuda else None,
            "wall": time.perf_counter() - start}


def row(r: dict) -> str:
    B = r["B"]
    if r["motion"]:
        med, p90 = 1e3 * statistics.median(r["motion"]), 1e3 * percentile(r["motion"], 0.9)
        motion = (f"median {med:9.3f} ms  p90 {p90:9.3f} ms  "
                  f"({1e3 * med / B:8.3f} us per stream; {len(r['motion'])} steps, "
                  f"{100 * statistics.mean(r['share']):.0f} % active)")
    else:
        motion = "no step with >= 90 % of the streams inside a motion"
    idle = f"idle median {1e3 * statistics.median(r['idle']):9.3f} ms" if r["idle"] else "no idle step"
    if r["syncs"]:
        s = r["syncs"]
        syncs = f"syncs per step {int(statistics.median(s))} (min {min(s)}, max {max(s)}, {len(s)} steps)"
    else:
        syncs = "syncs per step not counted"
    peak = f"; peak GPU memory {r['peak'] / 2**20:.0f} MiB" if r["peak"] is not None else ""
    return f"streams {B:>7}: inside motions {motion}; {idle}; {syncs}{peak}; {r['wall']:.1f} s"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    parser.add_argument("--device", default="cuda", choices=["cuda", "cpu"],
                        help="where the predictor runs (cuda: the first CUDA device; without one, the CPU smoke)")
    parser.add_argument("--smoke", action="store_true", help="1 and 100 streams, a few steps: that it runs")
    parser.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    parser.add_argument("--steps", type=int, default=None,
                        help="timed steps inside motions per batch (default 50; smoke 5)")
    args = parser.parse_args(argv)
    missing = args.device == "cuda" and not torch.cuda.is_available()
    if missing:
        args.device, args.smoke = "cpu", True
    device = torch.device(args.device)
    if device.type == "cpu":
        torch.set_num_threads(1)
    torch.manual_seed(0)
    print(machine_header(args.dtype))
    if missing:
        print("bench_gpu.py: no CUDA device here: running the CPU smoke (--device cpu --smoke) instead")
    if device.type == "cuda":
        props = torch.cuda.get_device_properties(device)
        print(f"device: {props.name}, {props.total_memory / 2**30:.0f} GiB, CUDA {torch.version.cuda}")
    else:
        print("device: cpu" + (" (smoke: that the script runs, not a timing)" if args.smoke else ""))
    dtype = getattr(torch, args.dtype)
    db = database(dtype)
    pred = MotionPredictor(db, OnlineConfig()).to(device)
    sizes = SMOKE_SIZES if args.smoke else SIZES
    n_motion = args.steps or (5 if args.smoke else 50)
    total = time.perf_counter()
    for B in sizes:
        try:
            r = bench(pred, db, B, device, n_motion, n_syncs=2 if args.smoke else 5, budget_s=40.0)
        except torch.cuda.OutOfMemoryError as error:  # (a row that says so, and the next batch still runs)
            print(f"streams {B:>7}: out of GPU memory ({str(error).splitlines()[0]})")
            torch.cuda.empty_cache()
            continue
        print(row(r), flush=True)
    print(f"total {time.perf_counter() - total:.1f} s")


if __name__ == "__main__":
    main()
