"""The online benchmark script runs every part (a smoke run: small, no ``torch.compile``; its figures are read by
people, never asserted). A change of the predictor's API once broke ``--part single`` unseen."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_online_benchmark_runs_every_part(capsys):
    threads = torch.get_num_threads()
    try:
        _script("bench_online").main(["--smoke"])
    finally:
        torch.set_num_threads(threads)  # (the script measures on one thread)
    out = capsys.readouterr().out
    for line in ("onset rows update + rule", "onset rows update only", "IEKF update (3 models):",
                 "IEKF update (3 models, generic fn)", "intent (<= 30 obs", "conditioning (1 obs",
                 "aten ops per step inside a motion", "(no_grad)", "(inference_mode)", "full step idle",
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
