"""Data-layer timings and the calibration of ``paper_like`` against the real squats.

Prints the median and spread of: generating ``paper_like(seed)``, loading the shipped CMU subset, and (where
``../shared/data`` is present) reading ``squats1.mot``, one AMC routine and the whole OpenCap set. Then, with the
same threshold rule on both, the squat figures of ``opencap-expert1/squats1.mot`` next to those of the synthetic
squats: standing hip flexion, repetition peaks and durations.

    python benchmarks/bench_datasets.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from torchmotion.data import read_amc, read_mot
from torchmotion.datasets import cmu_mocap6, default_root, opencap_expert1, paper_like


def timed(label, fn, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    print(f"{label:42s} median {statistics.median(times) * 1e3:8.1f} ms   min {min(times) * 1e3:8.1f}   max {max(times) * 1e3:8.1f}   (n={repeats})")


def repetitions(hip: np.ndarray, rate: float, above: float = 10.0, onset: float = 2.0):
    """Repetitions as excursions of hip flexion more than ``above`` deg over standing, widened to ``onset`` deg."""
    base = np.percentile(hip, 5)
    inside = np.flatnonzero(np.diff((hip > base + above).astype(int)))
    reps = []
    for s, e in zip(inside[::2] + 1, inside[1::2] + 1):
        while s > 0 and hip[s] > base + onset and hip[s - 1] < hip[s]:
            s -= 1
        while e < len(hip) - 1 and hip[e] > base + onset and hip[e + 1] < hip[e]:
            e += 1
        if e - s > 0.5 * rate:
            reps.append((s, e))
    return base, reps


def squat_figures(recordings):
    bases, peaks_hip, peaks_arm, durations, peak_phase = [], [], [], [], []
    for rec in recordings:
        hip = rec.select("hip_flexion_r").values[:, 0].double().numpy()
        arm = rec.select("arm_flex_r").values[:, 0].double().numpy()
        base, reps = repetitions(hip, rec.rate)
        bases.append(base)
        for s, e in reps:
            peaks_hip.append(hip[s:e].max())
            peaks_arm.append(arm[s:e].max())
            durations.append((e - s) / rec.rate)
            peak_phase.append(np.argmax(hip[s:e]) / (e - s))
    f = lambda x: f"{np.mean(x):6.1f} ± {np.std(x):4.1f}  [{np.min(x):6.1f}, {np.max(x):6.1f}]"  # noqa: E731
    return {
        "repetitions": f"{len(durations)}",
        "standing hip_flexion_r (deg)": f(bases),
        "peak hip_flexion_r (deg)": f(peaks_hip),
        "peak arm_flex_r (deg)": f(peaks_arm),
        "duration (s, >2 deg over standing)": f"{np.mean(durations):6.2f} ± {np.std(durations):4.2f}  [{np.min(durations):6.2f}, {np.max(durations):6.2f}]",
        "phase of the hip peak": f"{np.mean(peak_phase):6.2f} ± {np.std(peak_phase):4.2f}",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    root = default_root()
    print("== timings ==")
    timed("paper_like(seed=0)", lambda: paper_like(seed=0), args.repeats)
    timed("paper_like(seed=0, 3 joints)", lambda: paper_like(seed=0, joints=("arm_flex_r", "hip_flexion_r", "knee_angle_r")), args.repeats)
    timed("cmu_mocap6() shipped subset -> 100 Hz", lambda: cmu_mocap6(), args.repeats)
    squats = Path(root) / "opencap-expert1" / "squats1.mot"
    if squats.exists():
        timed("read_mot(squats1.mot) 1302 x 35", lambda: read_mot(squats), args.repeats)
        timed("opencap_expert1(root) 25 files", lambda: opencap_expert1(root), max(1, args.repeats // 2))
        timed("read_amc(13_29.amc) 4592 x 62", lambda: read_amc(Path(root) / "cmu-mocap6" / "amc" / "13_29.amc"), max(1, args.repeats // 2))
    else:
        print(f"(no real recordings at {root}: skipping file timings and the calibration table)")
        return
    print("\n== calibration: real squats vs synthetic squats (same threshold rule) ==")
    real = squat_figures([read_mot(squats), read_mot(squats.with_name("squatsAsym1.mot"))])
    data = paper_like(seed=0)
    synthetic = squat_figures([r for r in data.recordings if r.segments and r.segments[0].label == "squat"])
    stoop = squat_figures([r for r in data.recordings if r.segments and r.segments[0].label == "stoop"])
    print(f"{'':36s} {'squats1+squatsAsym1':34s} {'paper_like squat':34s} {'paper_like stoop':34s}")
    for key in real:
        print(f"{key:36s} {real[key]:34s} {synthetic[key]:34s} {stoop[key]:34s}")


if __name__ == "__main__":
    main()
