"""LiveMotionPredictor's inputs: samples and times ahead go to the predictor's dtype and device whatever they come
as (a float64 predictor fed Python floats gets float64 samples, not floats rounded to float32 first), and bad
input leaves the state untouched (issue 20, GPU-ready step)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.online.helpers import paper_like_database
from tests.online.test_predictor import played
from torchmotion.online import LiveMotionPredictor, MotionPredictor


@pytest.fixture(scope="module")
def database():
    return paper_like_database("ppca")[1].to(torch.float64)


@pytest.fixture(scope="module")
def pred(database):
    return MotionPredictor(database)


@pytest.fixture(scope="module")
def squat(database):
    """The squat model's mean played at its pace after 40 samples of rest, up to half the motion (float64)."""
    Y, start, n = played(database["squat"], 1.0, rest_before=40, rest_after=0)
    return Y[: start + n // 2]


def _assert_same(a, b, t):
    for name, x, y in zip(a._fields, a, b):
        if x.is_floating_point():
            torch.testing.assert_close(x, y, rtol=0.0, atol=0.0, equal_nan=True,
                                       msg=lambda m, n=name: f"sample {t}, {n}: {m}")
        else:
            assert torch.equal(x, y), f"sample {t}, {name}: {x} != {y}"


def _outputs(pred, samples):
    live = LiveMotionPredictor(pred)
    return live, [live.push(y) for y in samples]


def test_float64_predictor_gets_the_same_samples_from_lists_and_arrays(pred, squat):
    """Python floats are float64: a list of them gives exactly what the float64 tensor gives (torch.as_tensor of a
    list makes float32, which moved the angles by up to 4e-6 degrees and the outputs with them)."""
    Y = squat
    assert Y.dtype == torch.float64 and not torch.equal(Y.float().double(), Y)  # (the float32 rounding shows)
    live, ref = _outputs(pred, list(Y))
    assert live.active, "the squat's onset was not found: the comparison would cover idle steps only"
    for kind, samples in (("list", [y.tolist() for y in Y]), ("numpy float64", [y.numpy() for y in Y])):
        _, out = _outputs(pred, samples)
        for t, (a, b) in enumerate(zip(out, ref)):
            _assert_same(a, b, f"{t} ({kind})")


def test_float32_samples_equal_their_float64_values(pred, squat):
    """A float32 sample (tensor or array) is the float64 sample of the same value (exact conversion)."""
    Y = squat.float().double()  # values a float32 holds exactly
    live, ref = _outputs(pred, list(Y))
    assert live.active
    for kind, samples in (("tensor float32", [y.float() for y in Y]), ("numpy float32", [y.float().numpy() for y in Y])):
        _, out = _outputs(pred, samples)
        for t, (a, b) in enumerate(zip(out, ref)):
            _assert_same(a, b, f"{t} ({kind})")


def test_samples_reach_the_step_at_the_predictor_dtype_and_device(pred, monkeypatch):
    seen = []
    step = pred.step

    def spy(y, state):
        seen.append((y.dtype, y.device))
        return step(y, state)

    monkeypatch.setattr(pred, "step", spy)
    live = LiveMotionPredictor(pred)
    for sample in ([8.0, 5.0], (8, 5), np.array([8.0, 5.0], dtype=np.float32), torch.tensor([8.0, 5.0]),
                   torch.tensor([8, 5]), 0.5 * torch.ones(2, dtype=torch.float16)):
        live.push(sample)
    like = pred.tables.prior_mean
    assert seen == [(like.dtype, like.device)] * 6


def test_times_ahead_as_a_list_equal_the_float64_tensor(pred, squat):
    live, _ = _outputs(pred, list(squat))
    assert live.active
    ahead = [0.1, 0.2, 0.3]
    ref = live.predict(torch.tensor(ahead, dtype=torch.float64))
    for value in (ahead, np.array(ahead)):
        dist = live.predict(value)
        torch.testing.assert_close(dist.mean, ref.mean, rtol=0.0, atol=0.0)
        torch.testing.assert_close(dist.variance, ref.variance, rtol=0.0, atol=0.0)  # (a mixture under the belief)
        probe = ref.mean + 0.5
        torch.testing.assert_close(dist.log_prob(probe), ref.log_prob(probe), rtol=0.0, atol=0.0)


def test_bad_input_of_any_kind_leaves_the_state_untouched(pred):
    live = LiveMotionPredictor(pred)
    live.push([8.0, 5.0])
    state = live.state
    before = [t.clone() if isinstance(t, torch.Tensor) else t for t in state]
    for bad in ([True, False], np.array([True, False]), [1 + 2j, 3.0], np.array([1j, 2j])):
        with pytest.raises(TypeError, match="LiveMotionPredictor.push .*(bool|complex)"):
            live.push(bad)
    for bad in ([1.0, 2.0, 3.0], [[1.0, 2.0]], np.zeros(5)):
        with pytest.raises(ValueError, match=r"shape \(D,\)|joints"):
            live.push(bad)
    assert live.state is state
    for name, a, b in zip(state._fields, before, state):
        if isinstance(a, torch.Tensor):
            torch.testing.assert_close(a, b, rtol=0.0, atol=0.0, equal_nan=True,
                                       msg=lambda m, n=name: f"state.{n} changed on bad input: {m}")
    with pytest.raises(TypeError, match="LiveMotionPredictor.predict expects real times"):
        live.predict([True, False])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_a_cuda_predictor_takes_host_samples_and_matches_the_cpu_one(pred, database, squat):
    cuda = MotionPredictor(database, pred.config).to("cuda")
    Y = squat
    live_cpu, ref = _outputs(pred, list(Y))
    live_gpu, out = _outputs(cuda, [y.tolist() for y in Y])
    assert live_gpu.state.clock.device.type == "cuda" and live_gpu.active == live_cpu.active
    for t, (a, b) in enumerate(zip(out, ref)):
        assert a.active.device.type == "cuda"
        for name, x, y in zip(a._fields, a, b):
            if x.is_floating_point():
                torch.testing.assert_close(x.cpu(), y, rtol=1e-9, atol=1e-9, equal_nan=True)
            else:
                assert torch.equal(x.cpu(), y), f"sample {t}, {name}"
    dist = live_gpu.predict([0.1, 0.2])
    assert dist.mean.device.type == "cuda"

