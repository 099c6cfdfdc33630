"""Speed of the offline stages against their former implementations, side by side in one process (issue 20).

    .venv/bin/python benchmarks/bench_offline.py [--quick | --smoke] [--part ppca|align|calibration]

On one thread. Each row prints the median and the spread (min-max) of its repeats for the new path and the
former one (kept verbatim as the tests' reference: ``ppca_closed_form(..., method="exact")``,
``tests/align/_reference.py``, ``tests/models/_calibration_reference.py``), their ratio, and how far apart
their results are. Targets: PPCA by a truncated eigensolver (1,000 demos at D = 30 on 100 samples: 9.9 s
before); LTW/NLAAF alignment of 300 demonstrations <= 10 s (70-320 s for 100-300 before); ``calibrate_noise``
of 6 ProMPs of 24 channels <= 30 s (752 s before).

The former calibration costs about 7 s per left-out fit of a 24-channel ProMP, so it is timed on a few left-out
fits and its total for all of them is that median times their number (said so in the row). ``--quick`` runs in
under a minute on a quiet 2-core machine; ``--smoke`` is smaller still (that the script runs, not a timing).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._machine import machine_header  # noqa: E402
from tests.align._reference import reference_align_ltw_nlaaf  # noqa: E402
from tests.models._calibration_reference import reference_leave_one_out_scores  # noqa: E402
from tests.models._data import synthetic_demos  # noqa: E402
from torchmotion.align import align_demos  # noqa: E402
from torchmotion.models import ProMP  # noqa: E402
from torchmotion.models.calibration import leave_one_out_scores  # noqa: E402
from torchmotion.models.ppca import EXACT_MAX_SIZE, ppca_closed_form  # noqa: E402


def timed(fn, repeats: int) -> tuple[list[float], object]:
    out, times = None, []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return times, out


def spread(times: list[float]) -> str:
    return f"{statistics.median(times):8.3f} s ({min(times):.3f}-{max(times):.3f}, n={len(times)})"


def row(label: str, new: list[float], old: list[float], agreement: str, old_total: float | None = None) -> None:
    old_median = statistics.median(old) if old_total is None else old_total
    print(f"{label}: new {spread(new)}   former {spread(old)}   ratio {old_median / statistics.median(new):6.1f}x"
          f"   {agreement}")


def smooth_trajectories(n: int, N: int, D: int, seed: int = 0) -> torch.Tensor:
    """``(n, N * D)``: 8 smooth modes of decreasing size over all joints plus white noise (as the issue's runs)."""
    g = torch.Generator().manual_seed(seed)
    s = torch.linspace(0, 1, N, dtype=torch.float64)
    modes = torch.stack([torch.sin((k + 1) * 3.1 * s)[:, None] * torch.randn(D, generator=g, dtype=torch.float64)
                         for k in range(8)], -1)  # (N, D, 8)
    latent = torch.randn(n, 8, generator=g, dtype=torch.float64) * torch.logspace(1, 0, 8, dtype=torch.float64)
    noise = 0.5 * torch.randn(n, N, D, generator=g, dtype=torch.float64)
    return (torch.einsum("tdk,nk->ntd", modes, latent) + noise).reshape(n, N * D)


def bench_ppca(sizes, repeats: int) -> None:
    print("\n== PPCA closed form (m = 5, 100 samples x 30 joints, float64): truncated vs exact thin SVD ==")
    for n in sizes:
        Y = smooth_trajectories(n, 100, 30, seed=n)
        new, (W, _, s2) = timed(lambda: ppca_closed_form(Y, 5), repeats)
        old, (W0, _, s20) = timed(lambda: ppca_closed_form(Y, 5, method="exact"), repeats)
        gram, gram0 = W @ W.mT, W0 @ W0.mT
        agreement = (f"|W W^T - ref| / max {float((gram - gram0).abs().max() / gram0.abs().max()):.1e}, "
                     f"sigma^2 rel {float(((s2 - s20) / s20).abs()):.1e}")
        path = "exact SVD (small)" if min(Y.shape) < EXACT_MAX_SIZE else "subspace iteration"
        row(f"n = {n:5d} demos, {path}", new, old, agreement)


def squat_demos(n: int) -> list[torch.Tensor]:
    from torchmotion.datasets import paper_like

    demos, seed = [], 0
    while len(demos) < n:
        demos += [d.values for d in paper_like(seed=seed).demonstrations(label="squat")]
        seed += 1
    return demos[:n]


def bench_align(sizes, repeats: int, old_repeats: int) -> None:
    print("\n== LTW/NLAAF alignment (align_demos 'ltw_nlaaf', paper_like squats, 2 joints, float32, "
          "100 phase samples) ==")
    align_demos(squat_demos(4), 100.0)  # first-call imports and allocations out of the timings
    reference_align_ltw_nlaaf(squat_demos(4))
    for n in sizes:
        demos = squat_demos(n)
        mean_length = statistics.mean(d.shape[0] for d in demos)
        new, out = timed(lambda: align_demos(demos, 100.0), repeats)
        old, (_, warps, _) = timed(lambda: reference_align_ltw_nlaaf(demos), old_repeats)
        # the new path computes in float64: compare with the former one run in float64 too (its float32 run is
        # itself that far from its float64 run, see tests/align/test_batched.py)
        _, warps64, _ = reference_align_ltw_nlaaf([d.double() for d in demos])
        agreement = (f"warps vs former float64 {float((out.warps.double() - warps64).abs().max()):.1e}, "
                     f"vs former float32 {float((out.warps - warps).abs().max()):.1e} of a demo")
        row(f"n = {n:3d} demos ({mean_length:.0f} samples each)", new, old, agreement)


def bench_calibration(n_models: int, n_demos: int, n_basis: int, old_fits: int, repeats: int) -> None:
    D = 24
    print(f"\n== calibrate_noise: {n_models} ProMPs of {D} channels (K = {n_basis}, m = {D * n_basis}), "
          f"{n_demos} demos each on 100 samples, 41 scales, leave one demo out ==")
    scales = torch.logspace(-1, 4, 41, dtype=torch.float64)
    joints = [f"channel_{k}" for k in range(D)]
    data = [synthetic_demos(n=n_demos, N=100, D=D, seed=k) for k in range(n_models)]
    models = [ProMP(n_basis=n_basis).fit(Y, dur, joints, 100.0) for Y, dur in data]

    def all_models():
        return [leave_one_out_scores(model, Y, dur, scales) for model, (Y, dur) in zip(models, data)]

    new, scores = timed(all_models, repeats)
    # the former path on the first old_fits demonstrations of the first model: old_fits left-out fits, each
    # costing what one of the full run's costs (the conditioning dominates, not the fit); the new path on the same
    Y, dur = data[0][0][:old_fits], data[0][1][:old_fits]
    old, want = timed(lambda: reference_leave_one_out_scores(models[0], Y, dur, scales), 1)
    got = leave_one_out_scores(models[0], Y, dur, scales)
    per_fit = [t / old_fits for t in old]
    per_fit_new = [t / (n_models * n_demos) for t in new]
    total_old = statistics.median(per_fit) * n_models * n_demos
    rel = float(((got - want) / want).abs().max())
    print(f"per left-out fit: new {spread(per_fit_new)}   former {spread(per_fit)} (over {old_fits} fits)   "
          f"ratio {statistics.median(per_fit) / statistics.median(per_fit_new):6.1f}x   scores rel diff {rel:.1e}")
    print(f"all {n_models} models: new {spread(new)}   former {total_old:8.1f} s (its per-fit median x "
          f"{n_models * n_demos} fits)   chosen scales {[float(scales[int(s.argmax())]) for s in scores]}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(allow_abbrev=False)
    parser.add_argument("--quick", action="store_true", help="smaller sizes, fewer repeats (under a minute)")
    parser.add_argument("--smoke", action="store_true", help="every part once, tiny: that the script runs")
    parser.add_argument("--part", default="all", choices=["all", "ppca", "align", "calibration"])
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    print(machine_header("float64 (models, calibration); float32 demonstrations (alignment, computed in float64)"))
    if args.smoke:
        ppca, align, cal = dict(sizes=(240,), repeats=1), dict(sizes=(8,), repeats=1, old_repeats=1), \
            dict(n_models=1, n_demos=4, n_basis=4, old_fits=3, repeats=1)
    elif args.quick:
        ppca, align, cal = dict(sizes=(100, 300), repeats=3), dict(sizes=(24,), repeats=3, old_repeats=1), \
            dict(n_models=6, n_demos=8, n_basis=10, old_fits=3, repeats=1)
    else:
        ppca, align, cal = dict(sizes=(100, 300, 1000), repeats=5), \
            dict(sizes=(100, 300), repeats=3, old_repeats=1), \
            dict(n_models=6, n_demos=20, n_basis=20, old_fits=3, repeats=3)
    if args.part in ("all", "ppca"):
        bench_ppca(**ppca)
    if args.part in ("all", "align"):
        bench_align(**align)
    if args.part in ("all", "calibration"):
        bench_calibration(**cal)


if __name__ == "__main__":
    main()
