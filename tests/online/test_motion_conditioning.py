"""condition_progress of a large batch (the pending marks of the pairs that need it, listed) against one stream at a
time (the masked pass per mark), with pairs that have 0 to 5 marks pending and streams left out of the step."""

from __future__ import annotations

import pytest
import torch

from tests.online.helpers import paper_like_database
from torchmotion.online import MotionPredictor
from torchmotion.online.motion import condition_progress, model_phase


@pytest.fixture(scope="module")
def pred():
    return MotionPredictor(paper_like_database("ppca")[1])


def _inputs(pred, B: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    tb, cfg = pred.tables, pred.config
    st = pred.initial_state(B)
    dtype = st.speed.dtype
    M, C, D = tb.n_models, st.buffer.shape[1], tb.n_joints
    count = 150 + torch.randint(0, 60, (B,), generator=g)
    onset = (count - 100 - torch.randint(0, 30, (B,), generator=g)).to(dtype) + 0.3
    clock_shift = torch.randint(0, 5, (B,), generator=g)  # input samples skipped before (clock != count)
    slots = torch.arange(C)
    # the count index held in slot c: the last C counts, slot = index % C
    held = count[:, None] - 1 - torch.remainder(count[:, None] - 1 - slots, C)
    buffer = torch.randn(B, C, D, generator=g, dtype=dtype)
    buffer_clock = (held + clock_shift[:, None]).to(torch.int32)
    onset_clock = onset + clock_shift.to(dtype)
    speed = (0.8 + 0.45 * torch.rand(B, M, generator=g, dtype=dtype))
    elapsed = ((count - 1).to(dtype) - onset) / tb.rate  # seconds
    phase = model_phase(tb, speed, elapsed)
    k_target = torch.floor(phase / cfg.conditioning_every + 1e-9).long()
    n_cond = (k_target - torch.randint(0, 6, (B, M), generator=g)).clamp_min(0)
    run = torch.rand(B, generator=g) < 0.8
    # some prior conditioning: distinct means per pair
    mu = st.mu + 0.01 * torch.randn(st.mu.shape, generator=g, dtype=dtype)
    nis = torch.rand(B, M, generator=g, dtype=dtype)
    return dict(run=run, speed=speed, phase=phase, mu=mu, Sigma=st.Sigma, n_cond=n_cond, nis=nis, elapsed=elapsed,
                buffer=buffer, buffer_clock=buffer_clock, count=count, onset=onset, onset_clock=onset_clock)


@pytest.mark.parametrize("left_out", [False, True])
def test_large_batch_equals_one_stream_at_a_time(pred, left_out):
    B = 40  # 120 pairs: the listed path
    x = _inputs(pred, B)
    streams = None
    if left_out:  # the predictor passes a subset of the streams, reading the whole buffer by row
        streams = torch.arange(B - 1, -1, -1)
        x["buffer"], x["buffer_clock"] = x["buffer"].flip(0), x["buffer_clock"].flip(0)
    pending = ((x["phase"] / pred.config.conditioning_every + 1e-9).floor().long() - x["n_cond"]) * x["run"][:, None]
    assert set(pending.unique().tolist()) >= {0, 1, 2, 3, 4}  # several updates in sequence, uneven per pair
    batched = condition_progress(pred, **x, streams=streams)
    for b in range(B):
        one = {k: v[b : b + 1] for k, v in x.items() if k not in ("buffer", "buffer_clock")}
        if left_out:
            one.update(buffer=x["buffer"], buffer_clock=x["buffer_clock"])
            single = condition_progress(pred, **one, streams=streams[b : b + 1])
        else:
            one.update(buffer=x["buffer"][b : b + 1], buffer_clock=x["buffer_clock"][b : b + 1])
            single = condition_progress(pred, **one)
        for name, u, v in zip(("mu", "Sigma", "n_cond", "nis"), batched, single):
            torch.testing.assert_close(u[b : b + 1], v, rtol=1e-5, atol=1e-6, msg=lambda m, n=name: f"{n} {b}: {m}")
    assert torch.equal(batched[2], torch.where(x["run"][:, None], x["n_cond"] + pending, x["n_cond"]))
    assert not torch.equal(batched[0], x["mu"])  # something was conditioned


@pytest.mark.parametrize("dtype, D", [(torch.float32, 2), (torch.float64, 2), (torch.float32, 3)])
@pytest.mark.parametrize("subset", [False, True])
def test_read_buffer_many_indices_reads_the_rows_bit_for_bit(dtype, D, subset):
    """read_buffer of many indices (float32 pairs of joints: one 8-byte gather of the samples as int64) returns
    exactly the buffer's rows and clocks, NaN payloads and signed zeros included."""
    from torchmotion.online.steps import read_buffer

    g = torch.Generator().manual_seed(3)
    B, C, L = 40, 17, 30
    buffer = torch.randn(B, C, D, generator=g).to(dtype)
    buffer[3, 4, 0], buffer[5, 6, -1] = float("nan"), -0.0
    buffer_clock = torch.randint(0, 1 << 30, (B, C), generator=g, dtype=torch.int32)
    streams = torch.randperm(B, generator=g)[:25] if subset else None
    rows = streams if subset else torch.arange(B)
    index = torch.randint(0, 10 * C, (rows.numel(), L), generator=g)
    samples, clock = read_buffer(buffer, buffer_clock, index, streams)
    slot = torch.remainder(index, C)
    expected = buffer[rows[:, None], slot]
    assert samples.shape == (rows.numel(), L, D) and samples.dtype == dtype
    assert torch.equal(samples.view(-1).view(torch.uint8),
                       expected.contiguous().view(-1).view(torch.uint8))
    assert torch.equal(clock, buffer_clock[rows[:, None], slot])


def test_advance_motion_of_a_large_batch_runs_only_its_running_streams(pred, monkeypatch):
    """advance_motion with a run mask and enough streams idle (here 80 streams, about 80 % running, the threshold
    lowered) gathers the running streams and writes them back: every output bit for bit that of the masked pass,
    and the same gradient of the speed."""
    import torchmotion.online.motion as module

    B = 80
    x = _inputs(pred, B, seed=1)
    st = pred.initial_state(B)
    g = torch.Generator().manual_seed(5)
    y = x["buffer"][torch.arange(B), torch.remainder(x["count"] - 1, x["buffer"].shape[1])]
    run = x["run"]
    assert 0.6 * B < int(run.sum()) < 0.95 * B
    calls = []
    original = module._advance_running
    monkeypatch.setattr(module, "_advance_running", lambda *a: calls.append(1) or original(*a))

    def advance(compact: bool):
        monkeypatch.setattr(module, "_COMPACT_IDLE", 8 if compact else B + 1)
        speed = x["speed"].clone().requires_grad_(True)
        log_post = torch.randn(B, pred.tables.n_models, generator=g.manual_seed(7), dtype=x["speed"].dtype)
        out = module.advance_motion(pred, run, speed, st.variance, log_post, log_post.argmax(-1), x["mu"],
                                    x["Sigma"], x["n_cond"], x["nis"], st.origin, st.log_belief, y, x["elapsed"],
                                    x["buffer"],
                                    x["buffer_clock"], x["count"], x["onset"], x["onset_clock"])
        (out[0].sum() + out[2].sum() + out[4].sum()).backward()
        return [o.detach() for o in out], speed.grad

    (masked, grad_masked), n_masked = advance(False), len(calls)
    (compacted, grad_compacted), n_compacted = advance(True), len(calls) - n_masked
    assert (n_masked, n_compacted) == (0, 1)
    for u, v in zip(masked, compacted):
        assert u.dtype == v.dtype and bool(((u == v) | (u != u) & (v != v)).all())
    # the gradient's contributions are summed in another order (round-off: 1e-13 relative measured in float64);
    # the idle streams' speeds pass through unchanged either way
    assert grad_masked.dtype == torch.float64
    torch.testing.assert_close(grad_compacted, grad_masked, rtol=1e-12, atol=0.0)
    assert bool(grad_compacted[~run].eq(1.0).all()) and bool(grad_compacted[run].ne(1.0).any())
    assert not torch.equal(masked[0], x["speed"])  # the running streams moved


def test_step_output_of_a_large_batch_predicts_only_the_streams_in_a_motion(pred, monkeypatch):
    """step_output with enough streams idle (here 90, about half in a motion, the threshold lowered) predicts
    those in a motion only and scatters them into NaN rows: every field bit for bit that of the masked
    prediction, and the same gradient of the means."""
    import torchmotion.online.motion as module

    B = 90
    x = _inputs(pred, B, seed=2)
    st = pred.initial_state(B)
    g = torch.Generator().manual_seed(4)
    M = pred.tables.n_models
    active = torch.rand(B, generator=g) < 0.5
    selected = torch.randint(0, M, (B,), generator=g)
    log_post = torch.randn(B, M, generator=g, dtype=x["speed"].dtype)
    flags = torch.zeros(B, dtype=torch.bool)

    def output(few: bool):
        monkeypatch.setattr(module, "_PREDICT_IDLE", 8 if few else B + 1)
        mu = x["mu"].clone().requires_grad_(True)
        out = module.step_output(pred, flags | True, active, flags, flags, x["onset_clock"], x["speed"],
                                 x["elapsed"], log_post, selected, mu, st.Sigma, x["nis"])
        out.mean.nan_to_num(0.0).sum().backward()
        return out, mu.grad

    (masked, grad_masked), (few, grad_few) = output(False), output(True)
    for field, u, v in zip(masked._fields, masked, few):
        u, v = u.detach(), v.detach()
        assert u.dtype == v.dtype and bool(((u == v) | (u != u) & (v != v)).all()), field
    assert bool(few.mean[~active].isnan().all()) and not bool(few.mean[active].isnan().any())
    assert torch.equal(grad_masked, grad_few)
