"""Speed of the motion models against movement-primitives, side by side in one run on the same data.

    .venv/bin/python benchmarks/bench_models.py [--quick]

Prints median and inter-quartile range (p25-p75) of each timing, and the ratio to movement-primitives where it
has the same operation. Rows run in PyTorch's default (grad) mode; the conditioning target rows are repeated
under ``torch.no_grad`` and ``torch.inference_mode`` (how a controller runs them), the peer alongside. Data: 80 demonstrations of 200 samples x 2 joints; 3 ProMPs (K = 20 per joint, m = 40)
or PPCAs (m = 5) in the database. Targets (issue 3): conditioning 3 models on the 20 observations of a motion
>= 3x faster than movement-primitives conditions one; one single-observation update no slower than its
``condition_position``; ``log_prob`` of 30 observations against 3 models < 0.5 ms.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # one thread for NumPy too: fair
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from torchmotion.models import PPCA, MotionDatabase, ProMP  # noqa: E402

try:
    from movement_primitives.promp import ProMP as MPProMP
except ImportError:  # the comparison is optional; torchmotion's own figures still print
    MPProMP = None

JOINTS = ("hip_flexion_r", "knee_angle_r")


def demos(n=80, N=200, seed=0):
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 1, N)
    a = rng.normal(size=(n, 4))
    hip = 40 * np.sin(np.pi * s) * (1 + 0.1 * a[:, :1]) + 5 * a[:, 1:2] * s
    knee = 60 * np.sin(np.pi * s) ** 2 * (1 + 0.1 * a[:, 2:3]) + 3 * a[:, 3:4] * np.cos(2 * np.pi * s)
    return np.stack([hip, knee], -1) + 0.5 * rng.normal(size=(n, N, 2))


def timeit(fn, repeat=15, number=None):
    """Per-call seconds of ``repeat`` batches of ``number`` calls (auto-sized to ~20 ms per batch)."""
    fn()
    if number is None:
        t0 = time.perf_counter()
        fn()
        one = max(time.perf_counter() - t0, 1e-7)
        number = max(1, int(0.02 / one))
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        out.append((time.perf_counter() - t0) / number)
    return out


def timepair(fa, fb, repeat=15):
    """Like :func:`timeit` for two functions, alternating their batches so both see the same machine load."""
    sizes = []
    for f in (fa, fb):
        f()
        t0 = time.perf_counter()
        f()
        sizes.append(max(1, int(0.02 / max(time.perf_counter() - t0, 1e-7))))
    out = ([], [])
    for _ in range(repeat):
        for k, f in enumerate((fa, fb)):
            t0 = time.perf_counter()
            for _ in range(sizes[k]):
                f()
            out[k].append((time.perf_counter() - t0) / sizes[k])
    return out


def fmt(times):
    q = statistics.quantiles(times, n=4) if len(times) > 1 else [times[0]] * 3
    med = statistics.median(times)
    unit, k = ("ms", 1e3) if med >= 1e-4 else ("us", 1e6)
    return f"{med * k:9.3f} {unit} [{q[0] * k:.3f}-{q[2] * k:.3f}]", med


def row(name, ours, peer=None):  # noqa: D103
    text, med = fmt(ours)
    line = f"  {name:<58s} {text}"
    if peer is not None:
        ptext, pmed = fmt(peer)
        line += f" | movement-primitives {ptext} | speed-up x{pmed / med:.1f}"
    print(line)
    return med


def main(quick: bool = False) -> None:
    torch.set_num_threads(1)
    R = 5 if quick else 15
    Y = demos()
    Yt = torch.from_numpy(Y)
    n, N, D = Y.shape
    dur = torch.full((n,), 2.0, dtype=torch.float64)
    grid = np.linspace(0, 1, N)
    print(f"torch {torch.__version__}, 1 thread (NumPy too), float64, load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} cores; data {n} demos x {N} samples x {D} joints; "
          f"median [p25-p75] of {R} repeats")

    print("fitting (one model)")
    row("PPCA(m=5) closed form", timeit(lambda: PPCA(5).fit(Yt, dur, JOINTS, 100.0), repeat=R))
    row("PPCA(m=5) EM (PX-EM, random start, to 1e-10)", timeit(lambda: PPCA(5).fit(Yt, dur, JOINTS, 100.0, method="em"),
                                                          repeat=max(3, R // 3), number=1))
    row("ProMP(K=20) ridge + Gaussian", timeit(lambda: ProMP(20).fit(Yt, dur, JOINTS, 100.0), repeat=R))
    ours_em = lambda: ProMP(20).fit(Yt, dur, JOINTS, 100.0, method="em")  # noqa: E731
    if MPProMP is not None:
        pair = timepair(ours_em, lambda: MPProMP(D, 20).imitate(np.tile(grid, (n, 1)), Y), repeat=3)
    else:
        pair = (timeit(ours_em, repeat=3, number=1), None)
    row("ProMP(K=20) EM (peer: movement-primitives imitate, EM)", *pair)

    for kind, options in (("promp", {"n_basis": 20}), ("ppca", {"n_latent": 5})):
        data = {name: (Yt + 5 * i, dur) for i, name in enumerate(("squat", "stoop", "lift"))}
        db = MotionDatabase.from_aligned(data, model=kind, joint_names=JOINTS, rate=100.0, **options)
        st = db.stacked()
        one = db.models[0]
        print(f"{kind}: database of 3 models (m={st.n_latent})")
        mp = None
        if MPProMP is not None and kind == "promp":  # movement-primitives has no PPCA
            mp = MPProMP(D, 20).from_weight_distribution(one.prior_mean.numpy(), one.prior_covariance.numpy())
        noise = one.observation_noise.numpy()
        obs_idx = np.linspace(0, N - 1, 20).round().astype(int)
        s20 = torch.from_numpy(grid[obs_idx])
        y20 = Yt[3, obs_idx]
        s1, y1 = s20[5:6], y20[5:6]

        s1_3 = s1.expand(3, 1)
        s20_3 = s20.expand(3, 20)
        cond, _ = one.condition(s20, y20)
        sq = torch.linspace(0, 1, N, dtype=torch.float64)

        def chained():
            mu, Sigma = st.prior_mean, st.prior_covariance
            for k in range(20):
                mu, Sigma, _ = st.condition(s20_3[:, k:k + 1], y20[k:k + 1], 1e-3, mu, Sigma)

        ours = {
            "1": lambda: one.condition(s1, y1),
            "1x3": lambda: st.condition(s1_3, y1),
            "20x3": lambda: st.condition(s20_3, y20),
            "chain": chained,
            "pred": lambda: cond.predict_mean_var(sq),
        }
        if mp is not None:
            y_cov = np.diag(noise)
            mps = [MPProMP(D, 20).from_weight_distribution(m.prior_mean.numpy(), m.prior_covariance.numpy())
                   for m in db.models]

            def mp_chain():
                p = mp
                for t, y in zip(grid[obs_idx], Y[3, obs_idx]):
                    p = p.condition_position(y, y_cov=y_cov, t=t, t_max=1.0)
                return p
            cond_mp = mp_chain()
            peers = {
                "1": lambda: mp.condition_position(Y[3, obs_idx[5]], y_cov=y_cov, t=float(s1), t_max=1.0),
                "1x3": lambda: [p.condition_position(Y[3, obs_idx[5]], y_cov=y_cov, t=float(s1), t_max=1.0)
                                for p in mps],
                "20x3": mp_chain, "chain": mp_chain,
                "pred": lambda: (cond_mp.mean_trajectory(np.linspace(0, 1, N)),
                                 cond_mp.var_trajectory(np.linspace(0, 1, N))),
            }
            times = {k: timepair(ours[k], peers[k], repeat=R) for k in ours}
            times["1x3 vs 1"] = timepair(ours["1x3"], peers["1"], repeat=R)
        else:
            times = {k: (timeit(f, repeat=R), None) for k, f in ours.items()}
            times["1x3 vs 1"] = times["1x3"]
        row("1 observation, 1 model: model.condition", *times["1"])
        t1 = times["1x3 vs 1"]
        row("1 observation, 3 models: stacked.condition (peer: 1 model)", *t1)
        row("1 observation, 3 models: stacked.condition (peer: 3 models)", *times["1x3"])
        t20 = times["20x3"]
        row("20 observations, 3 models, one update: stacked.condition (peer: 1 model, 20 chained)", *t20)
        row("20 observations, 3 models, 20 chained updates (peer: 1 model, 20 chained)", *times["chain"])
        # The same target rows as a controller runs them: without autograd (torch.no_grad) and under
        # torch.inference_mode, the peer timed alongside in the same context (NumPy: no difference to it).
        modes = {"grad mode (as above)": (t1, times["1x3"], t20)}
        if mp is not None:
            for mode, ctx in (("no_grad", torch.no_grad), ("inference_mode", torch.inference_mode)):
                with ctx():
                    got = (timepair(ours["1x3"], peers["1"], repeat=R), timepair(ours["1x3"], peers["1x3"], repeat=R),
                           timepair(ours["20x3"], peers["20x3"], repeat=R))
                row(f"[{mode}] 1 observation, 3 models (peer: 1 model)", *got[0])
                row(f"[{mode}] 1 observation, 3 models (peer: 3 models)", *got[1])
                row(f"[{mode}] 20 observations, 3 models, one update (peer: 1 model, 20 chained)", *got[2])
                modes[mode] = got
        row(f"predicted mean + per-sample variance, {N} phases (peer: via full covariance)", *times["pred"])
        s30 = torch.linspace(0, 0.6, 30, dtype=torch.float64).expand(3, 30)
        y30 = Yt[7, :30 * 4:4]
        lp = row("log_prob, 30 observations x 3 models (stacked)", timeit(lambda: st.log_prob(y30, s30), repeat=R))
        if t1[1] is not None:  # the targets, from this run's medians (speed-up = peer time / ours)
            def ratio(pair):
                return statistics.median(pair[1]) / statistics.median(pair[0])

            for mode, (p1, p3, p20) in modes.items():
                r20, r1, r3 = ratio(p20), ratio(p1), ratio(p3)
                print(f"  targets, {mode}: 20 obs x 3 models x{r20:.2f} faster than the peer's 20 chained for one "
                      f"model (>= 3: {'met' if r20 >= 3 else 'NOT met'}); 1 obs x 3 models x{r1:.2f} of the peer's "
                      f"one-model update (>= 1: {'met' if r1 >= 1 else 'NOT met'}), x{r3:.2f} of its three-model "
                      f"update (>= 1: {'met' if r3 >= 1 else 'NOT met'})")
            print(f"  target: log_prob {lp * 1e3:.3f} ms (< 0.5: {'met' if lp < 5e-4 else 'NOT met'})")
        sB = torch.linspace(0, 0.6, 30, dtype=torch.float64).expand(64, 3, 30)
        yB = Yt[:64, :120:4]
        row("log_prob, 64 streams x 30 observations x 3 models", timeit(lambda: st.log_prob(yB, sB), repeat=R))
        s_now = torch.full((64, 3, 1), 0.4, dtype=torch.float64)
        row("mean + mean_derivative at 1 phase, 64 streams x 3 models",
            timeit(lambda: (st.mean(s_now), st.mean_derivative(s_now)), repeat=R))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    main(parser.parse_args().quick)
