"""Speed of the online predictor's stages on one core (issue 5; paper IV-A..IV-D timings for orientation).

Database of 3 PPCA models (paper-like squat, stoop, lift_knee; D = 2 joints). Prints median and 99th percentile
per call of: one onset-row update + onset evaluation, one IEKF update (3 models), one intent evaluation, one
conditioning, the aten ops of one in-motion step per stage (as dispatched, views included), one full ``step`` inside
a motion (eager under ``no_grad`` and under ``inference_mode`` as the live wrapper runs it, and ``torch.compile`` with
its compile time), the native step (``torchmotion.native``, numba: ``pip install torchmotion[fast]``) alternated with the
torch step in the same process with their ratios (median, p99), and one ``step`` for 1,000 streams with the time of its
stages (under both modes). Every figure but the native lines is the torch step's (the native step off). Study (i7-8650U, per call):
onset 90 ms, IEKF 3.4 ms, intent 3.9 ms, conditioning 0.06 ms. Targets: full step < 1 ms median and < 2 ms p99,
onset work < 0.2 ms per sample, 1,000-stream step < 10 ms.

    .venv/bin/python benchmarks/bench_online.py [--quick | --smoke] [--part single|many] [--no-native]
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
from torchmotion import settings  # noqa: E402
from torchmotion.native import available as native_available  # noqa: E402
from tests.online.helpers import aligned  # noqa: E402
from torchmotion.datasets import paper_like  # noqa: E402
from torchmotion.models import MotionDatabase  # noqa: E402
from torchmotion.online import MotionPredictor, OnlineConfig  # noqa: E402
from torchmotion.online.onset import detect_onset, update_rows  # noqa: E402
from torchmotion.online.steps import condition_on, estimate_intent, mean_function  # noqa: E402
from torchmotion.functional.phase_filter import iekf_phase_update  # noqa: E402
from torchmotion.functional.phase_filter_table import iekf_phase_update_table  # noqa: E402


def stats(times: list[float]) -> str:
    ms = sorted(t * 1e3 for t in times)
    p99 = ms[min(len(ms) - 1, int(0.99 * len(ms)))]
    return f"median {statistics.median(ms):8.3f} ms   p99 {p99:8.3f} ms   (n={len(ms)})"


def timed(fn, n: int) -> list[float]:
    fn()
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def op_counts(pred, db, play) -> str:
    """Median aten ops (as dispatched, views included) of one in-motion step and of its stages, along 3 motions."""
    from torch.utils._python_dispatch import TorchDispatchMode

    import torchmotion.online.motion as P
    import torchmotion.online.predictor as step_module

    stage = ["other"]

    class Count(TorchDispatchMode):
        def __init__(self):
            super().__init__()
            self.n = {}

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            self.n[stage[-1]] = self.n.get(stage[-1], 0) + 1
            return func(*args, **(kwargs or {}))

    def labelled(owner, name, label):
        f = getattr(owner, name)

        def g(*a, **k):
            stage.append(label)
            try:
                return f(*a, **k)
            finally:
                stage.pop()
        return f, g

    stages = [(P, "estimate_phase", "iekf"), (P, "estimate_intent", "intent"),
              (P, "condition_progress", "conditioning"), (step_module, "step_output", "output")]
    saved = []
    for owner, name, label in stages:
        f, g = labelled(owner, name, label)
        saved.append((owner, name, f))
        setattr(owner, name, g)
    counts: dict[str, list[int]] = {}
    try:
        for r in range(3):
            Ys = play(db[db.names[r % 3]], (0.9, 1.0, 1.2)[r % 3])
            st = pred.initial_state(1)
            for t in range(len(Ys)):
                if bool(st.active[0]):
                    with Count() as c:
                        _, st = pred.step(Ys[t : t + 1], st)
                    for key in ("iekf", "intent", "conditioning", "output", "other"):
                        counts.setdefault(key, []).append(c.n.get(key, 0))
                    counts.setdefault("total", []).append(sum(c.n.values()))
                else:
                    _, st = pred.step(Ys[t : t + 1], st)
    finally:
        for owner, name, f in saved:
            setattr(owner, name, f)
    med = {k: statistics.median(v) for k, v in counts.items()}
    return (f"median {med['total']:.0f} (max {max(counts['total'])}): IEKF {med['iekf']:.0f}, intent "
            f"{med['intent']:.0f}, conditioning {med['conditioning']:.0f} (mean "
            f"{statistics.mean(counts['conditioning']):.0f}), output {med['output']:.0f}, rest {med['other']:.0f}")


def database(dtype: torch.dtype) -> MotionDatabase:
    data = paper_like(seed=0)
    pairs = {label: aligned(data.demonstrations(label=label)) for label in ("squat", "stoop", "lift_knee")}
    db = MotionDatabase.from_aligned(pairs, model="ppca", joint_names=data.joint_names, rate=data.rate, n_latent=5)
    return db.to(dtype)


def played(model, speed=1.0, rest=60):
    T = float(model.duration)
    n = int(round(T / speed * model.rate))
    mean = model.mean(torch.linspace(0, 1, n + 1, dtype=model.prior_mean.dtype))
    Y = torch.cat([mean[:1].expand(rest, -1), mean, mean[-1:].expand(rest, -1)])
    return Y + 0.3 * torch.randn_like(Y)


def single_stream(pred, db, dtype, n: int, quick: bool, compile: bool = True, native: bool = True) -> None:
    """Each stage, and the whole step inside a motion, for one stream (eager, inference_mode, compiled unless not
    ``compile``; the native step beside the torch step unless not ``native``). The torch figures are taken with the
    native step off."""
    with settings.native_step(False):
        _single_stream_torch(pred, db, dtype, n, quick, compile)
    if native:
        native_stream(pred, db, quick)


def along_motions(pred, db, step_fn, repeats, cpu: list | None = None):
    """Seconds per call of ``step_fn`` on the samples inside a motion, along ``repeats`` played motions (and their
    thread CPU times appended to ``cpu``, when given)."""
    times = []
    for r in range(repeats):
        Ys = played(db[db.names[r % 3]], (0.9, 1.0, 1.2)[r % 3])
        st = pred.initial_state(1)
        for t in range(len(Ys)):
            c0, t0 = time.thread_time(), time.perf_counter()
            out, st = step_fn(Ys[t : t + 1], st)
            dt, dc = time.perf_counter() - t0, time.thread_time() - c0
            if bool(out.active[0]):
                times.append(dt)
                if cpu is not None:
                    cpu.append(dc)
    return times


def native_stream(pred, db, quick: bool) -> None:
    """The step inside a motion with the native kernels, alternated with the torch step (native off) in rounds in
    this process, under ``no_grad`` and ``inference_mode``: medians, p99 and their ratios. The detections (a few
    steps per motion, the torch step: they start the belief) are among the samples timed."""
    from torchmotion.native._jit import NUMBA_VERSION

    if not native_available():
        print("full step inside a motion, native:  numba not installed (pip install torchmotion[fast])")
        return
    if pred.config.phase != "belief":
        print(f"full step inside a motion, native:  not for phase {pred.config.phase!r} (the belief's kernels only)")
        return
    repeats, rounds = (1, 2) if quick else (2, 3)
    for mode in (torch.no_grad, torch.inference_mode):
        with mode():
            along_motions(pred, db, pred.step, 1)  # compiles the kernels (or loads them from numba's cache)
            nat, ref, nat_cpu, ref_cpu = [], [], [], []
            for _ in range(rounds):
                nat += along_motions(pred, db, pred.step, repeats, nat_cpu)
                with settings.native_step(False):
                    ref += along_motions(pred, db, pred.step, repeats, ref_cpu)
        label = mode.__name__
        print(f"full step inside a motion, native:  {stats(nat)}   ({label}, numba {NUMBA_VERSION})")
        print(f"  the torch step, alternated:       {stats(ref)}   ({label})")
        print(f"  native / torch: median {statistics.median(nat) / statistics.median(ref):.3f}x, "
              f"p99 {_p99(nat) / _p99(ref):.3f}x   ({label})")
        # the thread's CPU time leaves out the time it waited for a core (on a shared machine, most of the p99)
        print(f"  in thread CPU time: native {stats(nat_cpu)}; torch {stats(ref_cpu)}")
    y = played(db["squat"])[:1]
    with torch.no_grad():
        idle_state = pred.initial_state(1)  # (its next sample is no onset check: the native idle step)
        n = 100 if quick else 400
        nat, ref = [], []
        for _ in range(rounds):
            nat += timed(lambda: pred.step(y, idle_state), n)
            with settings.native_step(False):
                ref += timed(lambda: pred.step(y, idle_state), n)
    print(f"full step idle (no onset check), native: {stats(nat)}; torch {stats(ref)}; median "
          f"{statistics.median(nat) / statistics.median(ref):.3f}x   (no_grad)")


def _p99(times: list[float]) -> float:
    ordered = sorted(times)
    return ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]


def _single_stream_torch(pred, db, dtype, n: int, quick: bool, compile: bool = True) -> None:
    tb, cfg = pred.tables, pred.config
    Y = played(db["squat"], 1.1)
    with torch.no_grad():
        _, state = pred.run(Y[None, :200], return_state=True)  # inside the squat
    assert bool(state.active[0]), "benchmark stream is not inside a motion"
    y = Y[200:201]
    idle_state = pred.initial_state(1)
    with torch.no_grad():
        _, idle_state = pred.run(Y[None, :55], return_state=True)

    def onset_sample():
        rows = update_rows(tb, cfg, idle_state.rows, idle_state.row_start, y, idle_state.count,
                           torch.ones(1, dtype=torch.bool), None)
        detect_onset(tb, cfg, *rows, idle_state.count + 1, idle_state.min_start, torch.ones(1, dtype=torch.bool), None)

    def rows_only():
        update_rows(tb, cfg, idle_state.rows, idle_state.row_start, y, idle_state.count,
                    torch.ones(1, dtype=torch.bool), None)

    elapsed = ((state.clock - 1) - state.onset_clock).to(dtype) / tb.rate  # (the onset clock is float64)
    fn = mean_function(tb)
    noise_var = tb.sigma_avg**2

    def iekf_generic():  # any mean function with its slopes (Newton steps)
        iekf_phase_update(state.speed, state.variance, elapsed, y, fn, tb.duration, noise_var, pred.process_noise)

    def iekf():  # what the predictor runs: the fixed point found in the tables
        iekf_phase_update_table(state.speed, state.variance, elapsed, y, tb.mean, tb.grid_offset, tb.duration,
                                noise_var, pred.process_noise, scan=tb.mean_scan)

    def intent():
        estimate_intent(tb, cfg, state.speed, state.buffer, state.buffer_clock, state.count, state.onset,
                        state.onset_clock)

    phase = torch.full((1, tb.n_models), 0.4, dtype=dtype)

    def conditioning():  # all 3 models at once (the predictor conditions each at its own progress)
        condition_on(tb, state.mu, state.Sigma, phase, y, pred.conditioning_noise,
                     torch.ones(1, tb.n_models, dtype=torch.bool))

    with torch.no_grad():
        print(f"onset rows update + rule (1 sample): {stats(timed(onset_sample, n))}")
        print(f"onset rows update only  (1 sample): {stats(timed(rows_only, n))}")
        print(f"IEKF update (3 models):             {stats(timed(iekf, n))}")
        print(f"IEKF update (3 models, generic fn): {stats(timed(iekf_generic, n))}")
        print(f"intent (<= 30 obs, 3 models):       {stats(timed(intent, n))}")
        print(f"conditioning (1 obs, 3 models):     {stats(timed(conditioning, n))}")

        print(f"aten ops per step inside a motion:  {op_counts(pred, db, played)}")
        repeats = 2 if quick else 6
        eager = along_motions(pred, db, pred.step, repeats)
        print(f"full step inside a motion, eager:   {stats(eager)}   (no_grad)")

        def inference_step(y, st):  # how a live controller runs it (LiveMotionPredictor)
            with torch.inference_mode():
                return pred.step(y, st)

        print(f"full step inside a motion, eager:   {stats(along_motions(pred, db, inference_step, repeats))}"
              f"   (inference_mode)")
        idle = timed(lambda: pred.step(y, pred.initial_state(1)), n)
        print(f"full step idle (no onset check):    {stats(idle)}")

        if not compile:
            return
        t0 = time.perf_counter()
        compiled = torch.compile(pred.step, dynamic=False)
        along_motions(pred, db, compiled, 1)  # compiles, and runs the first motion
        compile_s = time.perf_counter() - t0
        comp = along_motions(pred, db, compiled, repeats)
        print(f"full step inside a motion, compiled:{stats(comp)}   (compile + first motion {compile_s:.1f} s)")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(allow_abbrev=False)
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--smoke", action="store_true",
                        help="every part once, small (64 streams, no torch.compile): that the script runs, not a timing")
    parser.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    parser.add_argument("--part", default="all", choices=["all", "single", "many"],
                        help="one stream's stages and step, the 1,000-stream step, or both")
    parser.add_argument("--no-native", action="store_true",
                        help="leave out the native step's lines (torchmotion.native; they need numba)")
    parser.add_argument("--phase", default="belief", choices=["belief", "iekf_paper"],
                        help="the predictor's phase estimate (OnlineConfig.phase): the default belief or the study's IEKF")
    args = parser.parse_args(argv)
    args.quick = args.quick or args.smoke
    torch.set_num_threads(1)
    torch.manual_seed(0)
    print(machine_header(args.dtype))
    dtype = getattr(torch, args.dtype)
    n = 3 if args.smoke else 100 if args.quick else 400
    db = database(dtype)
    cfg = OnlineConfig(phase=args.phase)
    pred = MotionPredictor(db, cfg)
    tb = pred.tables
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread, {args.dtype}; models {db.names}, "
          f"D={tb.n_joints}, m={tb.n_latent}, reference lengths {tb.reference_mask.sum(-1).tolist()}, "
          f"onset rows '{cfg.onset_rows}', phase grid {cfg.grid_size}, phase '{cfg.phase}'")

    if args.part in ("all", "single"):
        single_stream(pred, db, dtype, n, args.quick, compile=not args.smoke, native=not args.no_native)
    if args.part in ("all", "many"):
        many_streams(pred, db, 64 if args.smoke else 1000)


def many_streams(pred, db, B: int = 1000) -> None:
    """The step for ``B`` streams at different moments of their motions (over a whole run, after a warm-up run),
    with the mean time per step of each stage; under ``no_grad``, then under ``inference_mode`` (how a server that
    never backpropagates would run it: no version counters, no autograd dispatch), on the same streams."""
    def padded(Ys, n=350):
        return torch.cat([Ys, Ys[-1:].expand(max(0, n - len(Ys)), -1)])[:n]

    streams = torch.stack([padded(played(db[db.names[b % 3]], 0.8 + 0.45 * (b % 7) / 6, rest=20 + (b * 37) % 200))
                           for b in range(B)])
    for mode in (torch.no_grad, torch.inference_mode):
        times, cpu, n_active, parts = [], [], [], []
        with mode(), stage_timers() as spent:
            for repeat in range(2):  # the first pass warms up (allocations of the batch's sizes)
                st = pred.initial_state(B)
                for t in range(streams.shape[1]):
                    spent.clear()
                    t0, c0 = time.perf_counter(), time.thread_time()
                    out, st = pred.step(streams[:, t], st)
                    if repeat:
                        times.append(time.perf_counter() - t0)
                        cpu.append(time.thread_time() - c0)
                        n_active.append(int(out.active.sum()))
                        parts.append(dict(spent))
        busy = [x for x, a in zip(times, n_active) if a > 0.3 * B]
        label = mode.__name__
        print(f"step for {B} streams, {label} (all samples): {stats(times)}")
        print(f"step for {B} streams, {label} (>30% active): {stats(busy)}   mean active "
              f"{statistics.mean(n_active):.0f}")
        # the thread's CPU time leaves out the time it waited for a core (on a shared machine, most of the noise)
        print(f"  the same steps in thread CPU time: {stats([x for x, a in zip(cpu, n_active) if a > 0.3 * B])}")
        means = {k: 1e3 * statistics.mean(p.get(k, 0.0) for p in parts) for k in STAGES}
        rest = 1e3 * statistics.mean(times) - sum(means.values())
        print(f"  mean per step: {', '.join(f'{STAGES[k]} {v:.2f}' for k, v in means.items())}, rest {rest:.2f} ms")


#: the stages of a step timed in the many-streams run (names in torchmotion.online.predictor)
STAGES = {"advance_idle_rows": "onset rows", "detect_onset": "onset rule", "advance_motion": "in motion",
          "step_output": "output", "reset_rows": "reset"}


class stage_timers:
    """Time the step's stages (seconds per call, summed into the dict it yields, keyed by stage function)."""

    def __enter__(self) -> dict:
        import torchmotion.online.predictor as module

        self.module, self.saved, spent = module, {}, {}
        for name in STAGES:
            f = self.saved[name] = getattr(module, name)

            def timed_stage(*a, _f=f, _name=name, **k):
                t0 = time.perf_counter()
                try:
                    return _f(*a, **k)
                finally:
                    spent[_name] = spent.get(_name, 0.0) + time.perf_counter() - t0
            setattr(module, name, timed_stage)
        return spent

    def __exit__(self, *exc) -> None:
        for name, f in self.saved.items():
            setattr(self.module, name, f)


if __name__ == "__main__":
    main()
