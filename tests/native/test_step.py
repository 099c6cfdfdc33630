"""The native step against the torch step (the reference) on real step sequences: a predictor run over paper-like
recordings with ``settings.native_step`` on and off, every StepOutput field and the final state compared.

Tolerance: float64 1e-10 relative (and absolute, for values near 0), booleans and integers exactly; float32 1e-4
(torch rounds every intermediate to float32, the kernels compute in float64: the difference is float32 round-off
carried along the motion). That the native step actually ran is counted, so a dispatch that silently declines fails.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys

import pytest
import torch

# the native kernels need numba (pip install torchmotion[fast]); without it they are never used and these tests skip
pytest.importorskip("numba", reason="numba is not installed (pip install torchmotion[fast]): the native kernels are "
                                    "not used, and their tests skip")

import torchmotion.native.motion as native_motion
from tests.online.helpers import motion_recordings, paper_like_database
from torchmotion import settings
from torchmotion.native import MAX_STREAMS, native_applies
from torchmotion.online import MotionPredictor, OnlineConfig

LABELS = ("squat", "stoop", "lift_knee")
TOL = {torch.float64: dict(rtol=1e-10, atol=1e-10), torch.float32: dict(rtol=1e-4, atol=1e-4)}


@pytest.fixture
def native_calls(monkeypatch):
    """How many steps the native kernel completed (status OK)."""
    calls = {"ok": 0, "declined": 0}
    kernel = native_motion.motion_step

    def counted(*args):
        result = kernel(*args)
        calls["ok" if result[0] == native_motion.OK else "declined"] += 1
        return result

    monkeypatch.setattr(native_motion, "motion_step", counted)
    return calls


@pytest.fixture(scope="module")
def recordings():
    data, _ = paper_like_database("ppca", LABELS)
    return motion_recordings(data, LABELS)


def predictor(kind="ppca", dtype=torch.float64, **config):
    _, db = paper_like_database(kind, LABELS)
    return MotionPredictor(db, OnlineConfig(**config), dtype)


def both(pred, Y):
    """``(native, torch)`` outputs and final states of ``pred.run(Y)`` under ``no_grad``."""
    with torch.no_grad():
        native = pred.run(Y, return_state=True)
        with settings.native_step(False):
            reference = pred.run(Y, return_state=True)
    return native, reference


def assert_same(got, want, dtype, what=""):
    for name, a, b in zip(got._fields, got, want):
        assert a.dtype == b.dtype and a.shape == b.shape, f"{what}{name}: {a.dtype} {a.shape} vs {b.dtype} {b.shape}"
        if a.is_floating_point():
            torch.testing.assert_close(a, b, equal_nan=True, **TOL[dtype], msg=lambda m, n=name: f"{what}{n}: {m}")
        else:
            assert torch.equal(a, b), f"{what}{name} differs"


@pytest.mark.parametrize("kind", ["ppca", "promp"])
def test_native_step_equals_the_torch_step_along_recordings(recordings, native_calls, kind):
    """Three recordings of two motions each (squat, stoop, lift_knee): detection, the motions, their ends, the idle
    samples between (torch) and every in-motion sample (native) give the torch step's outputs and states."""
    pred = predictor(kind)
    ends = 0
    for rec in (recordings[0], recordings[len(recordings) // 2], recordings[-1]):
        Y = rec.values.to(torch.float64)[None]
        (out, state), (out_t, state_t) = both(pred, Y)
        assert_same(out, out_t, torch.float64, f"{kind} {rec.subject}: ")
        assert_same(state, state_t, torch.float64, f"{kind} {rec.subject} state: ")
        assert int(out_t.detected.sum()) >= 1  # (the sequence is a real one)
        ends += int(out_t.ended.sum())
    assert ends >= 2
    # the in-motion samples ran natively (none declined: all valid, every update positive definite)
    assert native_calls["ok"] > 300 and native_calls["declined"] == 0


def test_native_step_reads_the_parameters_as_they_are_now(recordings, native_calls):
    """Parameters changed after the first native step (an optimiser step in place, then ``refresh`` for Sigma_y):
    the native step computes with the new values, as the torch step does (its cached constants are rebuilt)."""
    pred = predictor("ppca")
    Y = recordings[0].values.to(torch.float64)[None]
    both(pred, Y[:, :300])  # constants cached with the initial values
    before = native_calls["ok"]
    with torch.no_grad():
        for name, factor in (("conditioning_noise", 8.0), ("belief_obs_weight", 2.5), ("observation_noise_scale", 3.0)):
            getattr(pred.params, f"raw_{name}").add_(math.log(factor))
        pred.refresh()
    (out, state), (out_t, state_t) = both(pred, Y)
    assert_same(out, out_t, torch.float64, "changed parameters: ")
    assert_same(state, state_t, torch.float64, "changed parameters, state: ")
    assert native_calls["ok"] > before + 100
    fresh = MotionPredictor(paper_like_database("ppca", LABELS)[1], OnlineConfig())
    with torch.no_grad():
        unchanged = fresh.run(Y)
    assert not torch.allclose(out.std.nan_to_num(), unchanged.std.nan_to_num())  # the change mattered


def test_native_step_float32(recordings, native_calls):
    pred = predictor("ppca", torch.float32)
    Y = recordings[0].values.to(torch.float32)[None]
    (out, state), (out_t, state_t) = both(pred, Y)
    assert_same(out, out_t, torch.float32)
    assert_same(state, state_t, torch.float32, "state: ")
    assert native_calls["ok"] > 100


def test_a_few_streams_and_gaps_of_invalid_samples(recordings, native_calls):
    """Three streams at once, staggered by a few samples (native where all three are in a motion), one of them with
    NaN samples and an angle beyond the limit inside its motion (those steps take the torch step)."""
    pred = predictor("ppca")
    Y = recordings[0].values.to(torch.float64)
    n = Y.shape[0] - 10
    streams = torch.stack([Y[0:n], Y[4:n + 4], Y[10:n + 10]]).clone()
    out_t = None
    with torch.no_grad(), settings.native_step(False):
        out_t = pred.run(streams)
    inside = out_t.active.all(0).nonzero()[:, 0]
    assert inside.numel() > 50
    t0 = int(inside[len(inside) // 3])
    streams[1, t0:t0 + 3] = float("nan")
    streams[1, t0 + 5, 0] = 1e200
    (out, state), (out_t, state_t) = both(pred, streams)
    assert not bool(out_t.valid_sample[1, t0:t0 + 3].any()) and not bool(out_t.valid_sample[1, t0 + 5])
    assert_same(out, out_t, torch.float64)
    assert_same(state, state_t, torch.float64, "state: ")
    assert native_calls["ok"] > 50 and native_calls["declined"] >= 4


def test_native_step_alternates_with_the_torch_step(recordings):
    """Switching it off and on in the middle of a motion: the state is the same either way."""
    pred = predictor("ppca")
    Y = recordings[0].values.to(torch.float64)[None]
    with torch.no_grad():
        with settings.native_step(False):
            want = pred.run(Y)
        state = pred.initial_state(1)
        outs = []
        for t in range(Y.shape[1]):
            with settings.native_step(t % 3 != 0):
                out, state = pred.step(Y[:, t], state)
            outs.append(out)
    got = type(want)(*(torch.stack(f, 1) for f in zip(*outs)))
    assert_same(got, want, torch.float64)


def test_dispatch_declines_where_the_torch_step_is_the_reference():
    pred = predictor("ppca")
    state = pred.initial_state(1)
    y = torch.zeros(1, pred.tables.n_joints, dtype=torch.float64)
    with torch.no_grad():
        assert native_applies(pred, y, state)
        with settings.native_step(False):
            assert not native_applies(pred, y, state)
        assert not native_applies(pred, y.float(), state)  # another dtype: the torch step converts it
        big = pred.initial_state(MAX_STREAMS + 1)
        assert not native_applies(pred, y.expand(MAX_STREAMS + 1, -1), big)
        iekf = predictor("ppca", phase="iekf_paper")
        assert not native_applies(iekf, y, iekf.initial_state(1))
        assert not native_applies(predictor("ppca", belief_intent_points=4), y, state)
    assert not native_applies(pred, y, state)  # autograd on
    with torch.inference_mode():
        assert native_applies(pred, y, state)


def test_gradients_take_the_torch_step(recordings, native_calls):
    """With autograd on, the step is the torch one: a loss backpropagates to the noise parameters."""
    pred = predictor("ppca")
    Y = recordings[0].values.to(torch.float64)[None, :400]
    out = pred.run(Y)
    loss = out.mean.nan_to_num(0.0).square().sum()
    loss.backward()
    assert native_calls["ok"] == 0
    assert pred.params.raw_conditioning_noise.grad is not None and torch.isfinite(pred.params.raw_conditioning_noise.grad)


def test_the_environment_turns_it_off():
    code = "from torchmotion import settings; print(settings.native_step.value())"
    env = dict(os.environ, TORCHMOTION_NATIVE="0", PYTHONPATH=os.getcwd())
    result = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert result.stdout.strip() == "False", result.stderr


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_idle_steps_give_the_torch_onset_rows_bit_for_bit(recordings, monkeypatch, dtype):
    """Onset decisions compare costs with thresholds: the native idle step's rows and starts are the torch step's
    exactly, at every sample of a recording (both steps in lockstep), and so are the detections."""
    import torchmotion.native.onset as native_onset

    calls = {"ok": 0}
    kernel = native_onset.idle_step

    def counted(*args):
        result = kernel(*args)
        calls["ok"] += result[0] == 0
        return result

    monkeypatch.setattr(native_onset, "idle_step", counted)
    pred = predictor("ppca", dtype)
    Y = recordings[0].values.to(dtype)[None]
    with torch.no_grad():
        a, b = pred.initial_state(1), pred.initial_state(1)
        detections = 0
        for t in range(Y.shape[1]):
            out_a, a = pred.step(Y[:, t], a)
            with settings.native_step(False):
                out_b, b = pred.step(Y[:, t], b)
            assert torch.equal(a.rows, b.rows) and torch.equal(a.row_start, b.row_start), f"rows differ at {t}"
            assert torch.equal(out_a.detected, out_b.detected) and torch.equal(out_a.onset, out_b.onset)
            assert torch.equal(a.buffer, b.buffer) and torch.equal(a.buffer_clock, b.buffer_clock)
            detections += int(out_b.detected.sum())
    assert detections >= 1 and calls["ok"] > 200
