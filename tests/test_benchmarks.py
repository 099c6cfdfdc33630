"""The online and offline benchmark scripts run every part (a smoke run: small, no ``torch.compile``; its figures are read by
people, never asserted). A change of the predictor's API once broke ``--part single`` unseen."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _check_machine_header(out: str, dtype: str) -> None:
    """The first line names the CPU, torch and its CPU capability, the dtype, the threads and the load."""
    first = out.splitlines()[0]
    assert first.startswith("machine: "), f"the benchmark's first line is not the machine header: {first!r}"
    for part in (f"torch {torch.__version__}", f"CPU capability {torch.backends.cpu.get_cpu_capability()}",
                 f"dtype {dtype}", "1 thread;", "load average "):
        assert part in first, f"machine header {first!r} lacks {part!r}"


def test_online_benchmark_runs_every_part(capsys):
    threads = torch.get_num_threads()
    try:
        _script("bench_online").main(["--smoke"])
    finally:
        torch.set_num_threads(threads)  # (the script measures on one thread)
    out = capsys.readouterr().out
    _check_machine_header(out, "float32")
    for line in ("onset rows update + rule", "onset rows update only", "IEKF update (3 models):",
                 "IEKF update (3 models, generic fn)", "intent (<= 30 obs", "conditioning (1 obs",
                 "aten ops per step inside a motion", "(no_grad)", "(inference_mode)", "full step idle",
                 "full step inside a motion, native",
                 "step for 64 streams, no_grad (>30% active)", "step for 64 streams, inference_mode (>30% active)"):
        assert line in out, f"bench_online.py --smoke printed no {line!r} line"
    assert out.count("mean per step: onset rows") == 2 and out.count("the same steps in thread CPU time") == 2


def test_output_dump_compares_equal_to_itself_and_finds_a_moved_value(tmp_path, capsys):
    script = _script("dump_outputs")
    # 8 of S1's recordings: the study's onset rule finds 3 onsets in them (paper_like seed 0), none in the first 2
    dump = script.dump(folds=1, max_streams=8, kinds=("ppca",))
    assert bool(dump["fold0/ppca/batched"]["detected"].any()) and bool(dump["fold0/ppca/single"]["detected"].any())
    assert script.compare(dump, dump, rtol=0.0) == 0
    moved = {key: dict(value) for key, value in dump.items()}
    phase = moved["fold0/ppca/batched"]["phase"].clone()
    where = phase.isfinite().nonzero()[0]
    phase[tuple(where)] += 1e-6
    moved["fold0/ppca/batched"]["phase"] = phase
    assert script.compare(moved, dump, rtol=0.0) == 1
    assert script.compare(moved, dump, rtol=1e-3) == 0
    out = capsys.readouterr().out
    fields = sum(len(value) for key, value in dump.items() if key != "settings")  # (grows with StepOutput)
    assert "fold0/ppca/batched.phase: max |diff|" in out and f"{fields - 1} of {fields} fields bit-identical" in out


def test_offline_benchmark_runs_every_part(capsys):
    threads = torch.get_num_threads()
    try:
        _script("bench_offline").main(["--smoke"])
    finally:
        torch.set_num_threads(threads)
    out = capsys.readouterr().out
    _check_machine_header(out, "float64")
    for line in ("== PPCA closed form", "== LTW/NLAAF alignment", "== calibrate_noise", "per left-out fit: new",
                 "all 1 models: new"):
        assert line in out, f"bench_offline.py --smoke printed no {line!r} line"
    assert len(re.findall(r"ratio +[0-9.]+x", out)) == 3  # one new-against-former ratio per part


def test_endurance_script_reports_memory_and_step_times_and_fails_on_growth(capsys):
    script = _script("endurance")
    threads = torch.get_num_threads()
    try:
        assert script.main(["--minutes", "0.05", "--every", "0.01"]) == 0  # 3 s of stream, a report each 0.6 s
        out = capsys.readouterr().out
        # a bound no process can meet: the exit status says so
        assert script.main(["--minutes", "0.02", "--every", "0.01", "--max-growth=-1e9"]) == 1
        failed = capsys.readouterr().out
    finally:
        torch.set_num_threads(threads)  # (the script runs on one thread, as a controller would)
    assert "stream: 300 samples (0.05 min at 100 Hz), float32" in out and "RSS before the first sample:" in out
    rows = [line for line in out.splitlines() if line.strip().endswith(tuple("0123456789")) and " min " in line]
    assert len(rows) == 5, out
    assert "RSS flat:" in out and "bound 8 MiB" in out
    assert "RSS GROWING:" in failed


def test_gpu_benchmark_smoke_prints_every_row_with_integer_sync_counts(capsys):
    threads = torch.get_num_threads()
    try:
        _script("bench_gpu").main(["--device", "cpu", "--smoke"])
    finally:
        torch.set_num_threads(threads)
    out = capsys.readouterr().out
    _check_machine_header(out, "float32")
    for B in (1, 100):
        line = next((x for x in out.splitlines() if x.startswith(f"streams {B:>7}: ")), None)
        assert line is not None, f"bench_gpu.py --smoke printed no row for {B} streams:\n{out}"
        assert "inside motions median" in line and "idle median" in line, line
        syncs = re.search(r"syncs per step (\S+) \(min (\S+), max (\S+), (\d+) steps\)", line)
        assert syncs, f"no sync count in {line!r}"
        assert all(re.fullmatch(r"[0-9]+", v) for v in syncs.groups()), f"sync counts are not integers: {line!r}"
        assert int(syncs.group(1)) > 0  # the step as it is syncs (issue 20): a counter that saw nothing is broken


def test_sync_counter_counts_item_and_nonzero_exactly():
    syncs = _script("_syncs")
    x = torch.arange(6.0)
    for mode in (torch.no_grad, torch.inference_mode):  # (inference_mode dispatches aten.item / is_nonzero)
        with mode():
            with syncs.SyncCounter() as counter:
                y = x * 2 + 1  # no sync: three ops on the device
                assert counter.count == 0
                y[2].item()
                assert counter.count == 1
                torch.nonzero(y > 4)
                assert counter.count == 2
                bool((y > 4).any())
                int(y.sum())
                y[y > 4]  # boolean mask: a data-dependent shape
                y.tolist()  # no aten op: seen through __torch_function__
            assert counter.count == 6, counter.ops
            assert set(counter.ops) >= {"nonzero", "index (bool mask)", "tolist"}
            assert sum(n for (op, _), n in counter.sites.items()) == 6
            with counter:
                y[torch.tensor([0, 2])]  # integer indices: no sync
            assert counter.count == 6
