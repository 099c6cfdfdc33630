"""DTW and soft-DTW speed against peer libraries, side by side in one run, on one CPU thread.

    python benchmarks/bench_dtw.py [--rounds 9] [--threads 1]

Cases (D = 2 joints, float64):

1. one DTW of a 30-sample window against a 150-sample reference;
2. a batch of 1,000 such pairs (torchmotion: one batched call; peers: their per-pair call in a loop,
   they have no batch-of-pairs call);
3. soft-DTW forward + backward for a batch of 64 pairs of 30 x 150.

Peers: dtaidistance (C; symmetric1 weights, returns sqrt of the cost), dtw-python (symmetric2 here,
``distance_only``), tslearn (``be="numpy"``; symmetric1, sqrt), tslearn ``SoftDTWLossPyTorch`` and pysdtw
(CPU; both symmetric1 soft-DTW, float32 arithmetic inside whatever the input dtype). Every engine is
timed once per round, rounds interleave the engines in rotating order (the machine is shared and noisy); printed: median,
spread (25th-75th percentile) and the ratio to torchmotion's median. Costs are cross-checked first.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
import warnings

# One core for everybody: numba (pysdtw, tslearn) would otherwise start its own worker threads, whose
# spinning after a parallel region slows every later small torch op on a 2-core machine by 10x.
_THREADS = sys.argv[sys.argv.index("--threads") + 1] if "--threads" in sys.argv else "1"
for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, _THREADS)

import numpy as np  # noqa: E402
import torch  # noqa: E402

from torchmotion.functional.dtw import dtw  # noqa: E402
from torchmotion.functional.soft_dtw import soft_dtw  # noqa: E402


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def run_cases(cases: dict, rounds: int, baseline: str) -> None:
    for fn in cases.values():  # warm-up (numba compilation, allocator)
        fn()
    times = {name: [] for name in cases}
    names = list(cases)
    for r in range(rounds):  # rotate the order: no engine always runs first (or right after another)
        for name in names[r % len(names):] + names[: r % len(names)]:
            times[name].append(timed(cases[name]))
    base = statistics.median(times[baseline])
    for name, ts in times.items():
        q = np.percentile(ts, [25, 50, 75]) * 1e3
        print(f"  {name:44s} median {q[1]:9.3f} ms  [{q[0]:.3f} .. {q[2]:.3f}]  x{q[1] / 1e3 / base:6.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--rounds", type=int, default=9)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    import pysdtw
    from dtaidistance import dtw_ndim
    from dtw import dtw as dtw_python
    from tslearn.metrics import SoftDTWLossPyTorch
    from tslearn.metrics import dtw as tslearn_dtw

    # after the peers' imports: some of them (numba, sklearn) reset the OpenMP thread count
    torch.set_num_threads(args.threads)

    gen = np.random.default_rng(0)
    n_pairs, tq, tr, dim = 1000, 30, 150, 2
    Q = gen.normal(size=(n_pairs, tq, dim))
    R = gen.normal(size=(n_pairs, tr, dim))
    q1, r1 = Q[0], R[0]
    tQ, tR = torch.from_numpy(Q), torch.from_numpy(R)
    tq1, tr1 = tQ[0], tR[0]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), {torch.get_num_interop_threads()} "
          f"inter-op; rounds {args.rounds}")

    # cross-check the semantics once
    ours1 = float(dtw(tq1, tr1, "symmetric1").cost)
    dtai = dtw_ndim.distance_fast(q1, r1) ** 2
    ours2 = float(dtw(tq1, tr1, "symmetric2").cost)
    dpy = dtw_python(q1, r1, dist_method="sqeuclidean", step_pattern="symmetric2", distance_only=True).distance
    tsl = tslearn_dtw(q1, r1, be="numpy") ** 2
    print(f"check: symmetric1 ours {ours1:.9f} dtaidistance^2 {dtai:.9f} tslearn^2 {tsl:.9f}; "
          f"symmetric2 ours {ours2:.9f} dtw-python {dpy:.9f}")

    print(f"\n1. one DTW, {tq} x {tr}, D={dim}")
    run_cases({
        "torchmotion dtw symmetric2": lambda: dtw(tq1, tr1, "symmetric2"),
        "torchmotion dtw symmetric2 open begin+end": lambda: dtw(tq1, tr1, "symmetric2", True, True,
                                                                 ("query", "reference")),
        "dtaidistance dtw_ndim.distance_fast": lambda: dtw_ndim.distance_fast(q1, r1),
        "dtw-python (symmetric2, distance_only)": lambda: dtw_python(q1, r1, dist_method="sqeuclidean",
                                                                     distance_only=True),
        "tslearn dtw be=numpy": lambda: tslearn_dtw(q1, r1, be="numpy"),
    }, args.rounds, "torchmotion dtw symmetric2")

    print(f"\n2. batch of {n_pairs} pairs, {tq} x {tr}, D={dim}")
    Ql, Rl = [np.ascontiguousarray(x) for x in Q], [np.ascontiguousarray(x) for x in R]
    run_cases({
        "torchmotion dtw symmetric1 (costs only)": lambda: dtw(tQ, tR, "symmetric1", return_accumulated=False),
        "torchmotion dtw symmetric2 (costs only)": lambda: dtw(tQ, tR, "symmetric2", return_accumulated=False),
        "torchmotion dtw symmetric2 (+ matrix)": lambda: dtw(tQ, tR, "symmetric2"),
        "torchmotion dtw symmetric2 open (+ starts)": lambda: dtw(tQ, tR, "symmetric2", True, True,
                                                                  ("query", "reference"), return_accumulated=False),
        "dtaidistance distance_fast x1000": lambda: [dtw_ndim.distance_fast(a, b) for a, b in zip(Ql, Rl)],
        "dtw-python x1000": lambda: [dtw_python(a, b, dist_method="sqeuclidean", distance_only=True)
                                     for a, b in zip(Ql[:1000], Rl[:1000])],
        "tslearn dtw be=numpy x1000": lambda: [tslearn_dtw(a, b, be="numpy") for a, b in zip(Ql, Rl)],
    }, max(3, args.rounds // 3), "torchmotion dtw symmetric1 (costs only)")

    print("\n3. soft-DTW forward + backward, batch 64, 30 x 150, D=2, gamma 1")
    sq = tQ[:64].clone().requires_grad_(True)
    sr = tR[:64].clone()
    sq32 = sq.detach().float().requires_grad_(True)
    pys = pysdtw.SoftDTW(gamma=1.0, use_cuda=False)
    tsl_loss = SoftDTWLossPyTorch(gamma=1.0)
    a = soft_dtw(sq, sr, 1.0, "symmetric1").detach()
    b = pys(sq.detach(), sr).detach().double()
    c = tsl_loss(sq.detach(), sr).detach().double()
    print(f"check: max |ours - pysdtw| {float((a - b).abs().max()):.2e}, max |ours - tslearn| "
          f"{float((a - c).abs().max()):.2e} (costs ~{float(a.mean()):.0f}; peers in float32)")

    def fwd_bwd(fn, x):
        def run():
            x.grad = None
            fn(x).sum().backward()
        return run

    run_cases({
        "torchmotion soft_dtw symmetric1 float64": fwd_bwd(lambda x: soft_dtw(x, sr, 1.0, "symmetric1"), sq),
        "torchmotion soft_dtw symmetric2 float64": fwd_bwd(lambda x: soft_dtw(x, sr, 1.0, "symmetric2"), sq),
        "torchmotion soft_dtw symmetric1 float32": fwd_bwd(lambda x: soft_dtw(x, sr.float(), 1.0, "symmetric1"),
                                                           sq32),
        "pysdtw SoftDTW (cpu)": fwd_bwd(lambda x: pys(x, sr), sq),
        "tslearn SoftDTWLossPyTorch": fwd_bwd(lambda x: tsl_loss(x, sr), sq),
    }, args.rounds, "torchmotion soft_dtw symmetric1 float64")


if __name__ == "__main__":
    main()
