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
    assert "fold0/ppca/batched.phase: max |diff|" in out and "25 of 26 fields bit-identical" in out
