"""Seeded fuzz of the online predictor: streams of mixed garbage through MotionPredictor.run in batches (issue 18).

Each stream is ``--length`` samples of one kind (seeded per stream): paper_like motions with rests (at their pace
or resampled 0.7-1.4x), the same with NaN bursts (1-300 samples, all joints or one), with +-inf samples, in radians
(wrong units), steps (jumps of up to 180 deg), exactly constant values, a very long rest, loud white noise, stretches
of finite but absurd angles (1e3 to 1e300 deg: beyond ``sample_limit`` they are skipped like inf), or a mixture of
pieces of all of these. The streams run in batches of 1, 3, 100 and the rest at once (the single-stream,
small and large-batch code paths); the first streams of the large batch are those of the small ones, whose outputs
must agree. Every output is checked:

- ``valid_sample`` is whether the sample is finite with every angle at most ``finfo.max ** 0.25``; ``timed_out`` implies ``ended``, ``ended`` and ``detected``
  imply ``active``;
- inside a motion (``active``, data or not): phase, speed, intent, mean and std finite, phases in [0, 1], the
  posterior sums to 1, the onset and selected model defined, and the time since the onset at most the timeout
  (``max_duration_factor T_nom`` of the selected model; a sample past it ends the motion);
- idle: phase, speed, intent, mean and std NaN, onset and selected -1.

    .venv/bin/python benchmarks/fuzz_online.py [--full] [--streams N] [--seed S] [--length T]

The CI test (tests/reliability/test_fuzz.py) runs 1,000 streams; ``--full`` runs 10,000.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.online.helpers import paper_like_database  # noqa: E402
from torchmotion import settings  # noqa: E402
from torchmotion.native import available as native_available  # noqa: E402
from torchmotion.online import MotionPredictor  # noqa: E402

KINDS = ("motions", "resampled", "nan_bursts", "inf", "radians", "steps", "constant", "long_rest", "noise", "huge",
         "mixed")


def _motions(recordings, T: int, g: torch.Generator, speed: float = 1.0) -> torch.Tensor:
    """Recordings in random order between rests (0.3-6 s) of their last posture plus noise, cut to T samples."""
    parts, n = [], 0
    last = recordings[0].values[:1].double()
    while n < T:
        values = recordings[int(torch.randint(len(recordings), (1,), generator=g))].values.double()
        if speed != 1.0:  # played at another pace: linear interpolation on a stretched time axis
            m = max(2, int(round(len(values) / speed)))
            x = torch.linspace(0, len(values) - 1, m, dtype=torch.float64)
            i0 = x.floor().long().clamp(max=len(values) - 2)
            w = (x - i0)[:, None]
            values = values[i0] * (1 - w) + values[i0 + 1] * w
        rest = int(torch.randint(30, 600, (1,), generator=g))
        parts += [last + 0.5 * torch.randn(rest, values.shape[1], generator=g, dtype=torch.float64), values]
        n += rest + len(values)
        last = values[-1:]
    return torch.cat(parts)[:T]


def make_stream(kind: str, recordings, T: int, seed: int) -> torch.Tensor:
    """One fuzz stream (T, D) float64 of ``kind`` (seeded)."""
    g = torch.Generator().manual_seed(seed)
    D = recordings[0].values.shape[1]

    def rand(*shape):
        return torch.rand(*shape, generator=g, dtype=torch.float64)

    def randint(lo, hi):
        return int(torch.randint(lo, hi, (1,), generator=g))

    if kind == "motions":
        return _motions(recordings, T, g)
    if kind == "resampled":
        return _motions(recordings, T, g, speed=0.7 + 0.7 * float(rand(1)))
    if kind in ("nan_bursts", "inf"):
        Y = _motions(recordings, T, g)
        for _ in range(randint(1, 8)):
            start = randint(0, T)
            length = randint(1, 300) if kind == "nan_bursts" else randint(1, 4)
            joints = slice(None) if float(rand(1)) < 0.7 else randint(0, D)
            value = float("nan") if kind == "nan_bursts" else (math.inf if float(rand(1)) < 0.5 else -math.inf)
            Y[start : start + length, joints] = value
        return Y
    if kind == "radians":
        return _motions(recordings, T, g) * (math.pi / 180)
    if kind == "steps":
        n_steps = randint(1, 12)
        edges = torch.sort(torch.randint(0, T, (n_steps,), generator=g)).values
        levels = 360 * rand(n_steps + 1, D) - 180
        index = torch.bucketize(torch.arange(T), edges, right=True)
        return levels[index] + 0.3 * torch.randn(T, D, generator=g, dtype=torch.float64)
    if kind == "constant":
        value = [0.0, float(recordings[0].values[0, 0]), float(200 * rand(1) - 100)][randint(0, 3)]
        return torch.full((T, D), value, dtype=torch.float64)
    if kind == "long_rest":
        t = torch.arange(T, dtype=torch.float64)[:, None] / 100
        return recordings[0].values[:1].double() + 0.6 * torch.sin(0.4 * torch.pi * t) \
            + 0.5 * torch.randn(T, D, generator=g, dtype=torch.float64)
    if kind == "noise":
        return 100 * torch.randn(T, D, generator=g, dtype=torch.float64)
    if kind == "huge":  # motions with stretches scaled by 1e3-1e300 (finite in float64; inf once cast to float32
        # above 3.4e38)
        Y = _motions(recordings, T, g)
        for _ in range(randint(1, 5)):
            start, length = randint(0, T), randint(1, 200)
            Y[start : start + length] *= 10.0 ** (3 + 297 * float(rand(1)))
        return Y
    if kind == "mixed":
        pieces, n = [], 0
        while n < T:
            part = make_stream(KINDS[randint(0, len(KINDS) - 1)], recordings, randint(20, T), randint(0, 2**31))
            pieces.append(part)
            n += len(part)
        return torch.cat(pieces)[:T]
    raise ValueError(f"unknown fuzz stream kind {kind!r}")


CHECKS = (
    "valid_sample = finite and |angle| <= finfo.max ** 0.25", "timed_out implies ended", "ended and detected imply active",
    "inside a motion: phase, speed, log_posterior, mean, std finite", "idle: all of them NaN", "std >= 0",
    "phases in [0, 1]", "posterior sums to 1 (1e-9 float64, 1e-3 float32)", "onset and selected defined in a motion, -1 idle",
    "no motion past its timeout", "the small batches' streams equal to round-off in the large batch (other streams' "
    "bad samples change nothing)",
)


def check(pred: MotionPredictor, Y: torch.Tensor, out, offset: int = 0) -> list[str]:
    """Every property of the module docstring on the outputs ``out`` (B, T, ...) of recordings ``Y``; returns one
    line per stream and property violated (stream numbers from ``offset``)."""
    problems = []
    M = pred.tables.n_models
    act = out.active
    # the posterior is normalised in log space from log-likelihoods of up to ~1e5 on garbage: float32 keeps ~1e-4
    # of it (|log p| = 0.07 from two terms near -4000 summed to 0.99990), float64 ~1e-12
    tol = 1e-3 if out.phase.dtype == torch.float32 else 1e-9

    def bad(name: str, violated: torch.Tensor) -> None:  # violated (B, T) bool
        for b in torch.nonzero(violated.any(-1)).flatten().tolist():
            t = int(torch.nonzero(violated[b]).flatten()[0])
            problems.append(f"stream {offset + b}: {name} (first at sample {t})")

    finite = (torch.isfinite(Y) & (Y.abs() <= torch.finfo(Y.dtype).max ** 0.25)).all(-1)
    bad("valid_sample is not whether the sample is finite and within finfo.max ** 0.25", out.valid_sample != finite)
    bad("timed_out without ended", out.timed_out & ~out.ended)
    bad("ended outside a motion", out.ended & ~act)
    bad("detected outside a motion", out.detected & ~act)
    for name in ("phase", "speed", "log_posterior"):
        x = getattr(out, name)
        bad(f"{name} not finite inside a motion", act & ~torch.isfinite(x).all(-1))
        bad(f"{name} not NaN while idle", ~act & ~torch.isnan(x).all(-1))
    for name in ("mean", "std"):
        x = getattr(out, name)
        bad(f"{name} not finite inside a motion", act & ~torch.isfinite(x).all(-1))
        bad(f"{name} not NaN while idle", ~act & ~torch.isnan(x).all(-1))
    bad("std negative", act & (out.std < 0).any(-1))
    bad("phase outside [0, 1]", act & ((out.phase < 0) | (out.phase > 1)).any(-1))
    total = out.log_posterior.double().exp().sum(-1)
    bad("posterior does not sum to 1", act & ((total - 1).abs() > tol))
    bad("onset or selected undefined inside a motion", act & ((out.onset < 0) | (out.selected < 0) | (out.selected >= M)))
    bad("onset or selected defined while idle", ~act & ((out.onset != -1) | (out.selected != -1)))
    t = torch.arange(Y.shape[1], dtype=torch.float64)
    elapsed = (t - out.onset_time.double()) / pred.rate
    limit = pred._max_duration.double()[out.selected.clamp_min(0)]
    bad("a motion ran past its timeout", act & ~out.ended & (elapsed > limit + 1.0 / pred.rate))
    return problems


def run_fuzz(n_streams: int, seed: int = 0, length: int = 1000, dtype: torch.dtype = torch.float64,
             small: tuple[int, ...] = (1, 1, 3, 100), verbose: bool = True) -> dict:
    """Run and check ``n_streams`` fuzz streams: the first ones in batches of ``small``, then the rest in one
    batch whose first streams repeat those of the small batches (their outputs compared). Where numba is installed
    the small batches of up to 8 streams take the native step: its outputs are checked and compared with the torch
    step's (:func:`_same_native`), and the torch step's with the large batch's (the torch step throughout). Returns a
    summary with ``problems`` (empty when every check held)."""
    t0 = time.perf_counter()
    data, db = paper_like_database("ppca", ("squat", "stoop", "lift_knee"))
    pred = MotionPredictor(db, dtype=dtype)
    recordings = data.recordings
    kinds = [KINDS[i % len(KINDS)] for i in range(n_streams)]
    Y = torch.stack([make_stream(k, recordings, length, seed * 1_000_003 + i) for i, k in enumerate(kinds)])
    Y = Y.to(dtype)
    problems, batches, start = [], [], 0
    for size in small:
        if start + size <= n_streams:
            batches.append((start, start + size))
            start += size
    repeated = min(start, 8, n_streams - start)  # small-batch streams repeated at the front of the large batch
    stats = dict.fromkeys(("stream-samples", "skipped", "active", "detected", "ended", "timed_out"), 0)
    small_outputs = {}
    scale = float(pred.tables.joint_range.abs().max())  # the size of the data's terms (degrees here)
    with torch.no_grad():
        for lo, hi in batches:
            out = pred.run(Y[lo:hi])  # (a few streams: the native step where numba is installed)
            problems += check(pred, Y[lo:hi], out, lo)
            if native_available():  # the native step against the torch step; the torch one against the large batch
                with settings.native_step(False):
                    reference = pred.run(Y[lo:hi])
                for field, x, want in zip(out._fields, out, reference):
                    if not _same_native(x, want, field, dtype, scale):
                        problems.append(f"streams {lo}-{hi - 1}: {field} of the native step differs from the torch step")
                out = reference
            for b in range(lo, hi):
                small_outputs[b] = type(out)(*(x[b - lo] for x in out))
            _tally(stats, out)
        if start < n_streams:
            rows = torch.cat([torch.arange(repeated), torch.arange(start, n_streams)])
            with settings.native_step(False):  # (the torch step throughout, as the small batches' reference)
                out = pred.run(Y[rows])
            problems += check(pred, Y[rows[repeated:]], type(out)(*(x[repeated:] for x in out)), start)
            _tally(stats, type(out)(*(x[repeated:] for x in out)))
            for b in range(repeated):
                for field, x, want in zip(out._fields, out, small_outputs[b]):
                    if not _same(x[b], want, field):
                        problems.append(f"stream {b}: {field} in the large batch differs from its small batch")
    summary = {"streams": n_streams, "length": length, "seconds": time.perf_counter() - t0, "problems": problems,
               "batches": [hi - lo for lo, hi in batches] + ([n_streams - start + repeated] if start < n_streams
                                                             else []), **stats}
    if verbose:
        print(f"{n_streams} streams x {length} samples ({stats['stream-samples']} stream-samples, "
              f"{stats['skipped']} skipped) in batches {summary['batches']}: {stats['detected']} onsets, "
              f"{stats['ended']} ends ({stats['timed_out']} timed out), {stats['active']} samples in motions; "
              f"{len(problems)} problems; {summary['seconds']:.1f} s", flush=True)
        for line in problems[:50]:
            print("  " + line)
    return summary


def _tally(stats: dict, out) -> None:
    stats["stream-samples"] += out.active.numel()
    stats["skipped"] += int((~out.valid_sample).sum())
    for name in ("active", "detected", "ended", "timed_out"):
        stats[name] += int(getattr(out, name).sum())


def _same_native(a: torch.Tensor, b: torch.Tensor, field: str, dtype: torch.dtype, scale: float = 1.0) -> bool:
    """The native step's output against the torch step's, for a predictor of ``dtype``: integers and booleans equal;
    floats in float64 to 1e-9, in float32 to 1e-4 relative and ``1e-4 * scale`` absolute, ``scale`` the size of the
    data's terms (the database's largest posture, ~200 degrees). The native kernels compute in float64 from the
    float32 state, where torch rounds every intermediate to float32, so the two differ by float32's own error: a
    predicted mean near 0 is a sum of terms near 100 degrees, and on fuzz stream 1 (float32, seed 1) it is 0.010
    (native) and 0.008 (torch) from the float64 predictor's, 0.0014 from each other (the NIS: 0.06 and 0.05, 0.012).
    The log-posterior is compared as probabilities, as in :func:`_same`."""
    if not a.is_floating_point():
        return torch.equal(a, b)
    if field == "log_posterior":
        atol = 1e-3 if dtype == torch.float32 else 1e-9
        return bool(torch.isclose(a.exp(), b.exp(), rtol=0.0, atol=atol, equal_nan=True).all())
    rtol, atol = (1e-4, 1e-4 * scale) if dtype == torch.float32 else (1e-9, 1e-9)
    return bool(torch.isclose(a, b, rtol=rtol, atol=atol, equal_nan=True).all())


def _same(a: torch.Tensor, b: torch.Tensor, field: str = "") -> bool:
    """Equal, NaN where the other is NaN, floats to round-off (batches of other sizes may take other kernels; the
    tolerances of ``torch.testing.assert_close``).

    The log-posterior is compared as probabilities: a batch of 64 or more takes the intent's pivots by elimination,
    fewer by Cholesky, and a losing model's log-posterior near -2e5 then differs by float32 round-off of that
    number (0.3, 1.6e-6 relative, measured on a paper-like stream), which says nothing about the posterior; the
    probabilities agree to the accuracy ``check`` asks of their sum."""
    if not a.is_floating_point():
        return torch.equal(a, b)
    if field == "log_posterior":
        atol = 1e-3 if a.dtype == torch.float32 else 1e-9
        return bool(torch.isclose(a.exp(), b.exp(), rtol=0.0, atol=atol, equal_nan=True).all())
    rtol, atol = (1.3e-6, 1e-5) if a.dtype == torch.float32 else (1e-7, 1e-7)
    return bool(torch.isclose(a, b, rtol=rtol, atol=atol, equal_nan=True).all())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--full", action="store_true", help="10,000 streams (default 1,000, as CI)")
    parser.add_argument("--streams", type=int, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--length", type=int, default=1000, help="samples per stream")
    parser.add_argument("--dtype", default="float64", choices=["float64", "float32"],
                        help="the predictor's dtype (default float64, the models')")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    n = args.streams or (10_000 if args.full else 1_000)
    print(f"fuzz: {n} streams x {args.length} samples, {args.dtype}, seed {args.seed}, kinds {', '.join(KINDS)}")
    print("checked at every sample of every stream: " + "; ".join(CHECKS))
    summary = {"problems": []}
    totals: dict[str, int] = {}
    # the full run in chunks of 1,000 (memory of the stacked outputs; every chunk has its own small batches)
    for chunk, first in enumerate(range(0, n, 1000)):
        part = run_fuzz(min(1000, n - first), seed=args.seed * 10_007 + chunk, length=args.length,
                        dtype=getattr(torch, args.dtype))
        summary["problems"] += part["problems"]
        for key in ("stream-samples", "skipped", "active", "detected", "ended", "timed_out"):
            totals[key] = totals.get(key, 0) + part[key]
    print("fuzz total: " + ", ".join(f"{v} {k}" for k, v in totals.items()) + "; "
          + ("no problems" if not summary["problems"] else f"{len(summary['problems'])} problems"))
    return 1 if summary["problems"] else 0


if __name__ == "__main__":
    sys.exit(main())
