"""The predictor's phase belief: its state against the belief recomputed from scratch on the prefix, batching,
the onset origin, the mixture forecast, gradients."""

from __future__ import annotations

import pytest
import torch
from torch.distributions import MixtureSameFamily

from tests.online.helpers import paper_like_database
from tests.online.test_predictor import played
from torchmotion.functional.phase_belief import belief_log_weights
from torchmotion.online import MotionPredictor, OnlineConfig


@pytest.fixture(scope="module")
def db():
    return paper_like_database("ppca")


@pytest.fixture(scope="module")
def run_played(db):
    _, database = db
    Y, start, n = played(database["squat"], 1.1)
    pred = MotionPredictor(database, OnlineConfig(phase="belief"), torch.float64)
    with torch.no_grad():
        state = pred.initial_state(1)
        outs, states = [], []
        for t in range(Y.shape[0]):
            out, state = pred.step(Y[None, t], state)
            outs.append(out)
            states.append(state)
    return pred, Y, start, n, outs, states


def test_belief_state_is_the_belief_of_the_whole_prefix(run_played):
    """At every step of the motion, the carried log-weights equal those recomputed from scratch on every sample
    from the earliest origin on (the grid's prior plus each sample's evidence)."""
    pred, Y, start, n, outs, states = run_played
    det = next(t for t, o in enumerate(outs) if bool(o.detected[0]))
    onset = int(outs[det].onset[0])
    first = onset + int(pred.config.belief_origin_min)
    for t in (det, det + 7, det + 60):
        st = states[t]
        assert bool(st.active[0])
        ts = torch.arange(first, t + 1, dtype=torch.float64)
        want = belief_log_weights(Y[first : t + 1][None], (ts - onset)[None], torch.ones(1, ts.shape[0]),
                                  pred.belief_grid, pred.tables.duration_samples, pred.tables.belief_table,
                                  pred.config.belief_obs_weight)
        torch.testing.assert_close(st.log_belief, want, rtol=1e-9, atol=1e-6)


def test_belief_finds_the_origin_before_the_detection_and_the_speed(run_played):
    pred, Y, start, n, outs, states = run_played
    det = next(t for t, o in enumerate(outs) if bool(o.detected[0]))
    late = int(outs[det].onset[0]) - start
    k = start + int(0.5 * n)
    origin_error = float(outs[k].motion_start[0]) - start
    # the mean starts slowly from rest: the detection is late; the belief's origin much less so
    assert abs(origin_error) < max(3.0, 0.5 * abs(late))
    # an earlier origin and a slower speed give the same phase until the motion has gone on: the speed is
    # resolved late (at 50 % it is 1.05 under the prior N(1, P0))
    late_k = start + int(0.9 * n)
    assert float(outs[late_k].speed[0, 0]) == pytest.approx(1.1, abs=0.05)
    assert pred.names[int(outs[k].selected[0])] == "squat"
    true_phase = (k - start) / n
    assert float(outs[k].phase[0, 0]) == pytest.approx(true_phase, abs=0.03)


def test_forecast_is_a_mixture_over_the_belief(run_played):
    pred, Y, start, n, outs, states = run_played
    early, late = states[start + int(0.15 * n)], states[start + int(0.8 * n)]
    ahead = torch.linspace(0.0, 0.3, 7, dtype=torch.float64)
    for st in (early, late):
        dist = pred.predict(st, ahead)
        assert isinstance(dist, MixtureSameFamily)
        assert dist.batch_shape == (1,) and dist.event_shape == (7 * pred.tables.n_joints,)
        assert bool(dist.mean.isfinite().all()) and bool(dist.log_prob(dist.mean).isfinite().all())
    ahead_r, dist_r = pred.predict_remaining(late, n_points=10)
    assert ahead_r.shape == (1, 10) and dist_r.event_shape == (10 * pred.tables.n_joints,)


@pytest.mark.parametrize("points", [0, 32])
def test_batched_streams_equal_one_at_a_time(db, points):
    """(points: the intent from the belief's own evidence, or marginalised over its 32 best points.)"""
    _, database = db
    Ys = [played(database[name], v, rest_before=r, seed=k)[0] for k, (name, v, r) in
          enumerate([("squat", 1.0, 60), ("stoop", 0.9, 75), ("squat", 1.2, 50)])]
    T = min(y.shape[0] for y in Ys)
    Y = torch.stack([y[:T] for y in Ys])
    pred = MotionPredictor(database, OnlineConfig(phase="belief", belief_intent_points=points), torch.float64)
    with torch.no_grad():
        batched = pred.run(Y)
        for b in range(3):
            one = pred.run(Y[b : b + 1])
            for field in ("detected", "active", "selected"):
                assert torch.equal(getattr(batched, field)[b], getattr(one, field)[0]), field
            for field in ("phase", "log_posterior", "mean", "motion_start"):
                torch.testing.assert_close(getattr(batched, field)[b], getattr(one, field)[0], equal_nan=True,
                                           rtol=1e-9, atol=1e-9)


def test_intent_and_phase_are_differentiable_in_the_stream(db):
    """Inside a motion, the intent and the phase have gradients with respect to the samples (the onset rows are
    hard DTW: the samples before the detection are taken as data)."""
    _, database = db
    Y, start, n = played(database["stoop"], 1.0)
    pred = MotionPredictor(database, OnlineConfig(phase="belief"), torch.float64)
    state = pred.initial_state(1)
    t = 0
    with torch.no_grad():
        while not bool(state.active[0]):
            _, state = pred.step(Y[None, t], state)
            t += 1
    rest = Y[t : start + n // 2].clone().requires_grad_(True)
    for k in range(rest.shape[0]):
        out, state = pred.step(rest[None, k], state)
    assert bool(out.active[0])
    (out.log_posterior[0, 0] + out.phase[0].sum()).backward()
    assert rest.grad is not None and bool(rest.grad.abs().sum() > 0) and bool(rest.grad.isfinite().all())
