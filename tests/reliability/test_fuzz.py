"""The seeded fuzz of the online predictor at CI size: 1,000 streams of mixed garbage (benchmarks/fuzz_online.py,
whose ``--full`` runs 10,000): no crash, outputs finite inside motions and NaN when idle, phases in [0, 1],
posteriors summing to 1, no motion past its timeout, the small batches' streams equal in the large batch (so bad
samples of other streams change nothing of theirs). The checker itself is shown to find each kind of violation."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest
import torch

from tests.online.helpers import paper_like_database
from torchmotion.online import MotionPredictor

ROOT = Path(__file__).resolve().parents[2]
LABELS = ("squat", "stoop", "lift_knee")


@pytest.fixture(scope="module")
def fuzz():
    spec = importlib.util.spec_from_file_location("_fuzz_online", ROOT / "benchmarks" / "fuzz_online.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_fuzz_of_1000_streams_holds_every_property(fuzz):
    summary = fuzz.run_fuzz(1000, seed=0, length=800, verbose=False)
    assert not summary["problems"], "\n".join(summary["problems"][:30])
    assert summary["batches"][:4] == [1, 1, 3, 100] and sum(summary["batches"]) > 1000  # every path, 8 repeated
    # the fuzz reached what it is for: skipped samples, onsets, ends by phase and by timeout
    assert summary["skipped"] > 10_000 and summary["detected"] > 100
    assert 0 < summary["timed_out"] < summary["ended"]


def test_fuzz_in_float32_holds_every_property(fuzz):
    # float32 is where finite garbage overflows (a 1e30 angle's square): 1e30 made the posterior NaN before such
    # samples were skipped; the huge kind is every 11th stream, kind 9
    summary = fuzz.run_fuzz(110, seed=1, length=800, dtype=torch.float32, small=(1, 8), verbose=False)
    assert not summary["problems"], "\n".join(summary["problems"][:30])
    assert summary["detected"] > 10 and summary["skipped"] > 1000


def test_every_kind_of_stream_is_made_and_seeded(fuzz):
    recordings = paper_like_database("ppca", LABELS)[0].recordings
    for i, kind in enumerate(fuzz.KINDS):
        Y = fuzz.make_stream(kind, recordings, 500, seed=i)
        assert Y.shape == (500, 2) and Y.dtype == torch.float64, kind
        assert torch.equal(Y.nan_to_num(), fuzz.make_stream(kind, recordings, 500, seed=i).nan_to_num()), kind
        assert not torch.equal(Y.nan_to_num(), fuzz.make_stream(kind, recordings, 500, seed=i + 100).nan_to_num()) \
            or kind == "constant", kind
    assert bool(torch.isnan(fuzz.make_stream("nan_bursts", recordings, 500, 3)).any())
    assert bool(torch.isinf(fuzz.make_stream("inf", recordings, 500, 3)).any())
    huge = fuzz.make_stream("huge", recordings, 500, 3)
    assert bool(torch.isfinite(huge).all()) and float(huge.abs().max()) > 1e3
    constant = fuzz.make_stream("constant", recordings, 500, 3)
    assert bool((constant == constant[0]).all())


@pytest.fixture(scope="module")
def clean_run(fuzz):
    data, db = paper_like_database("ppca", LABELS)
    pred = MotionPredictor(db)
    Y = torch.stack([fuzz.make_stream("motions", data.recordings, 800, seed) for seed in (2, 3)])
    with torch.no_grad():
        out = pred.run(Y)
    assert bool(out.active.any(-1).all()), "both streams should contain a motion"
    return pred, Y, out


def test_the_checker_finds_each_violation(fuzz, clean_run):
    pred, Y, out = clean_run
    assert fuzz.check(pred, Y, out) == []
    act = out.active

    def broken(**fields):
        return fuzz.check(pred, Y, out._replace(**fields))

    phase = out.phase.clone()
    phase[act] = 1.5
    assert any("phase outside [0, 1]" in p for p in broken(phase=phase))
    log_post = out.log_posterior.clone()
    log_post[act] = math.log(0.5)
    assert any("posterior does not sum to 1" in p for p in broken(log_posterior=log_post))
    mean = out.mean.clone()
    mean[act] = float("nan")
    assert any("mean not finite inside a motion" in p for p in broken(mean=mean))
    mean = out.mean.clone()
    mean[~act] = 0.0
    assert any("mean not NaN while idle" in p for p in broken(mean=mean))
    valid = out.valid_sample.clone()
    valid[0, 3] = False
    assert any("valid_sample" in p for p in broken(valid_sample=valid))
    ended = out.ended.clone()
    ended[~act] = True
    assert any("ended outside a motion" in p for p in broken(ended=ended))
    # a motion kept active without end long past the timeout
    onset_time = out.onset_time.clone()
    onset_time[act] = -1e6
    assert any("ran past its timeout" in p for p in broken(onset_time=onset_time, ended=torch.zeros_like(out.ended)))
    # the batch comparison: a moved value is found, round-off of the log-posterior's losing models is not
    assert not fuzz._same(out.phase[0], out.phase[0] + 1e-4)
    assert fuzz._same(out.phase[0], out.phase[0].clone())
    assert not fuzz._same(out.log_posterior[0], out.log_posterior[0].flip(-1), "log_posterior")


def test_bad_samples_of_other_streams_change_nothing(fuzz, clean_run):
    """Two clean streams beside streams of NaN, inf, absurd and loud values: their outputs are those of the two
    run alone (to round-off: batches of another size may take other kernels)."""
    pred, Y, alone = clean_run
    T, D = Y.shape[1:]
    bad = torch.stack([
        torch.full((T, D), float("nan"), dtype=Y.dtype),
        torch.full((T, D), float("inf"), dtype=Y.dtype),
        torch.full((T, D), 1e200, dtype=Y.dtype),
        100 * torch.randn(T, D, generator=torch.Generator().manual_seed(0), dtype=Y.dtype),
        Y[0].clone().index_fill_(0, torch.arange(100, 400, 7), float("nan")),
    ])
    with torch.no_grad():
        together = pred.run(torch.cat([bad[:3], Y, bad[3:]]))
    for field, x, want in zip(alone._fields, together, alone):
        assert fuzz._same(x[3:5], want, field), field
    assert not bool(together.valid_sample[:3].any()) and not bool(together.active[:3].any())
