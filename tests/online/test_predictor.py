"""MotionPredictor: onsets on paper-like data, speed recovery, intent, batching, run == step, bad input, gradients."""

from __future__ import annotations

import math

import pytest
import torch

from tests.online.helpers import motion_recordings, paper_like_database
from torchmotion.online import LiveMotionPredictor, MotionPredictor, OnlineConfig, PredictorState


@pytest.fixture(scope="module")
def db():
    return paper_like_database("ppca")


def played(model, speed: float, rest_before: int = 60, rest_after: int = 80, noise: float = 0.3, seed: int = 0):
    """The model's mean played at ``speed`` times its nominal pace between two rests, plus white noise."""
    g = torch.Generator().manual_seed(seed)
    T = float(model.duration)
    n = int(round(T / speed * model.rate))
    s = torch.linspace(0, 1, n + 1, dtype=torch.float64)
    mean = model.mean(s)
    Y = torch.cat([mean[:1].expand(rest_before, -1), mean, mean[-1:].expand(rest_after, -1)])
    return Y + noise * torch.randn(Y.shape, generator=g, dtype=torch.float64), rest_before, n


def nan_equal(a: torch.Tensor, b: torch.Tensor, **kw) -> None:
    if a.is_floating_point():
        torch.testing.assert_close(a, b, equal_nan=True, **kw)
    else:
        assert torch.equal(a, b)


@pytest.mark.parametrize("speed", [0.8, 1.25])
def test_recovers_speed_and_intent_on_played_mean(db, speed):
    data, database = db
    model = database["squat"]
    Y, start, n = played(model, speed)
    pred = MotionPredictor(database)
    with torch.no_grad():
        out = pred.run(Y[None])
    det = torch.nonzero(out.detected[0]).flatten()
    assert len(det) >= 1
    # the mean starts slowly from rest, so the first ~10 samples of the motion barely differ from the rest
    assert abs(int(out.onset[0, det[0]]) - start) <= 12
    k = start + int(0.8 * n)  # 80 % into the motion
    assert bool(out.active[0, k])
    assert float(out.speed[0, k, 0]) == pytest.approx(speed, rel=0.1)
    assert database.names[int(out.selected[0, k])] == "squat"
    assert float(out.log_posterior[0, k].exp()[0]) > 0.9
    # the motion ends near its true end and the phase stays in [0, 1] throughout
    ph = out.phase[0][out.active[0]]
    assert float(ph.min()) >= 0 and float(ph.max()) <= 1
    ends = torch.nonzero(out.ended[0]).flatten()
    assert len(ends) >= 1 and abs(int(ends[0]) - (start + n)) <= 0.15 * n


def test_mhe_phase_method_tracks_speed(db):
    _, database = db
    Y, start, n = played(database["stoop"], 1.2)
    with torch.no_grad():
        out = MotionPredictor(database, OnlineConfig(phase="mhe")).run(Y[None, : start + int(0.9 * n)])
    k = start + int(0.8 * n)
    assert bool(out.active[0, k])
    assert float(out.speed[0, k, 1]) == pytest.approx(1.2, rel=0.1)
    assert database.names[int(out.selected[0, k])] == "stoop"


def test_onsets_on_paper_like_recordings(db):
    """Most true onsets found within 25 samples (0.25 s), and no detection outside a motion (a detection inside a
    labelled motion is late, not false: the evaluation's P+; a slow start is found up to 60 samples late)."""
    data, database = db
    recs = motion_recordings(data)[::8][:6]
    T = max(r.values.shape[0] for r in recs)
    Y = torch.stack([torch.cat([r.values, r.values[-1:].expand(T - r.values.shape[0], -1)]) for r in recs])
    pred = MotionPredictor(database)
    with torch.no_grad():
        out = pred.run(Y.double())
    hits = total = false = 0
    for b, r in enumerate(recs):
        onsets = [int(out.onset[b, t]) for t in torch.nonzero(out.detected[b]).flatten()]
        truth = [s.start for s in r.segments]
        total += len(truth)
        hits += sum(any(abs(o - t) <= 25 for o in onsets) for t in truth)
        false += sum(not any(s.start - 40 <= o < s.end for s in r.segments) for o in onsets)
    assert hits >= 0.6 * total, (hits, total)
    assert false == 0


def test_never_moving_stream_has_no_onset(db):
    _, database = db
    g = torch.Generator().manual_seed(1)
    rest = database["squat"].mean(torch.zeros(1, dtype=torch.float64))
    Y = rest + 0.5 * torch.randn(1, 400, 2, generator=g, dtype=torch.float64)
    with torch.no_grad():
        out = MotionPredictor(database).run(Y)
    assert not bool(out.active.any())
    assert torch.all(out.onset == -1) and torch.all(out.selected == -1)
    assert bool(torch.isnan(out.mean).all())


def test_batched_step_equals_per_stream_and_run_equals_step(db):
    _, database = db
    Y1, _, _ = played(database["squat"], 1.0, rest_before=40, rest_after=30, seed=1)
    Y2, _, _ = played(database["stoop"], 0.9, rest_before=120, rest_after=10, seed=2)
    T = min(len(Y1), len(Y2))
    Y3 = Y1[:T].clone()
    Y3[50:53] = float("nan")  # bad samples inside the motion of one stream only
    Y3[100, 1] = float("inf")
    Y = torch.stack([Y1[:T], Y2[:T], Y3])
    pred = MotionPredictor(database)
    with torch.no_grad():
        batched = pred.run(Y)
        for b in range(3):
            single = pred.run(Y[b : b + 1])
            for field, x, y in zip(batched._fields, batched, single):
                nan_equal(x[b : b + 1], y, msg=lambda m, f=field: f"{f}: {m}")
        # run == repeated step (with the state carried by hand)
        state = pred.initial_state(3)
        for t in range(T):
            out, state = pred.step(Y[:, t], state)
            for x, y in zip(out, batched):
                nan_equal(x, y[:, t])
    assert bool(batched.active[0].any()) and bool(batched.active[1].any())
    assert not bool(batched.valid_sample[2, 50]) and not bool(batched.valid_sample[2, 100])


def test_streams_taken_from_a_large_batch_go_on_alone_as_in_it(db, monkeypatch):
    """Streams taken from a large batch (``PredictorState.select``: its onset rows are defined only where its own
    update reads them) go on with single-stream steps, which read whole rows, and come back into a batch
    (``PredictorState.cat``): every output equals the stream's own single-stream run."""
    from torchmotion.functional import staggered_live, streaming_dtw

    _, database = db
    Y1, _, _ = played(database["squat"], 1.0, rest_before=40, rest_after=30, seed=1)
    Y2, _, _ = played(database["stoop"], 0.9, rest_before=70, rest_after=10, seed=2)
    T = min(len(Y1), len(Y2))
    Y = torch.stack([Y1[:T], Y2[:T]])
    Y[1, 20:23] = float("nan")
    pred = MotionPredictor(database)
    with torch.no_grad():
        want = pred.run(Y)
        cells = pred.initial_state(1).rows.numel()
        monkeypatch.setattr(streaming_dtw, "_MANY_CELLS", 2 * cells)  # two streams: the large batch; one: not
        # (what the large batch leaves undefined poisoned: a single-stream update reading it would go wrong)
        monkeypatch.setattr(staggered_live, "_empty_like", lambda t: torch.full_like(t, float("nan"))
                            if t.is_floating_point() else torch.full_like(t, 200))
        outs, state = [], pred.initial_state(2)
        for t in range(T):
            if t == 50:  # both idle, their rows partly live: apart
                parts = [state.select(b) for b in range(2)]
            if 50 <= t < 200:
                steps = [pred.step(Y[b : b + 1, t], parts[b]) for b in range(2)]
                parts = [s for _, s in steps]
                out = type(steps[0][0])(*(torch.cat(x) for x in zip(*(o for o, _ in steps))))
                if t == 199:
                    state = PredictorState.cat(parts)
            else:
                out, state = pred.step(Y[:, t], state)
            outs.append(out)
    assert bool(want.detected[:, 50:200].any(-1).all())  # both onsets found by the single-stream steps
    for field, x, y in zip(want._fields, zip(*outs), want):
        nan_equal(torch.stack(x, 1), y, msg=lambda m, f=field: f"{f}: {m}")


def test_bad_samples_leave_state_untouched(db):
    _, database = db
    pred = MotionPredictor(database)
    Y, _, _ = played(database["squat"], 1.0, rest_before=40)
    with torch.no_grad():
        _, state = pred.run(Y[None, :150], return_state=True)
        assert bool(state.active[0])
        out, new = pred.step(torch.tensor([[float("nan"), 3.0]]), state)
    assert not bool(out.valid_sample[0]) and bool(out.active[0])
    for name, a, b in zip(state._fields, state, new):
        if name == "clock":
            assert int(b[0]) == int(a[0]) + 1  # only the input clock advances
        else:
            nan_equal(a, b, msg=lambda m, n=name: f"{n}: {m}")


def test_wrong_joint_count_names_the_joints(db):
    _, database = db
    pred = MotionPredictor(database)
    with pytest.raises(ValueError, match="arm_flex_r"):
        pred.step(torch.zeros(1, 3), pred.initial_state(1))
    live = LiveMotionPredictor(pred)
    with pytest.raises(ValueError, match="hip_flexion_r"):
        live.push(torch.zeros(5))
    out = live.push(torch.tensor([8.0, 5.0]))
    assert not bool(out.active) and int(live.state.clock[0]) == 1


def test_bool_and_complex_samples_are_refused(db):
    """Joint angles are real: bool and complex samples raise TypeError at every entry point (torch would read
    True as 1 degree and a complex angle as its real part), and the live state is left as it was; integer
    samples are angles and run."""
    _, database = db
    pred = MotionPredictor(database)
    state = pred.initial_state(1)
    for bad in (torch.ones(1, 2, dtype=torch.bool), torch.ones(1, 2, dtype=torch.complex128)):
        with pytest.raises(TypeError, match=f"MotionPredictor.step .*{bad.dtype}"):
            pred.step(bad, state)
        with pytest.raises(TypeError, match=f"MotionPredictor.run .*{bad.dtype}"):
            pred.run(bad[:, None])
    live = LiveMotionPredictor(pred)
    live.push(torch.tensor([8.0, 5.0]))
    for bad in (torch.tensor([True, False]), torch.tensor([8.0 + 1j, 5.0]), [True, False]):
        with pytest.raises(TypeError, match="LiveMotionPredictor.push .*(bool|complex)"):
            live.push(bad)
    assert int(live.state.clock[0]) == 1
    out = live.push(torch.tensor([8, 5]))  # integer degrees
    assert bool(out.valid_sample) and int(live.state.clock[0]) == 2
    with pytest.raises(TypeError, match="torch.Tensor"):
        pred.step([[8.0, 5.0]], state)


@pytest.mark.parametrize("grid_size", [2, 10, 101])
def test_small_phase_grids_run(db, grid_size):
    """Grids smaller than the IEKF table search's windows (17 nodes, then 136) run (G <= 135 raised IndexError,
    issue 18): a squat is found, followed and ended, with finite outputs, also where the data then jump back to the
    motion's start (the search runs down the whole grid)."""
    _, database = db
    model = database["squat"]
    Y, start, n = played(model, 1.0, rest_before=60, rest_after=60)
    jump = Y.clone()
    jump[start + n // 3 :] = Y[:1]  # back at the rest posture a third into the motion
    with torch.no_grad():
        out = MotionPredictor(database, OnlineConfig(grid_size=grid_size)).run(torch.stack([Y, jump]))
    assert bool(out.detected[0].any()) and bool(out.ended[0].any())
    act = out.active
    for field in (out.phase, out.speed, out.mean, out.std, out.log_posterior):
        assert bool(torch.isfinite(field[act]).all())
    assert bool(((out.phase[act] >= 0) & (out.phase[act] <= 1)).all())


@pytest.mark.parametrize("grid_size", [1, 0, -5, 2.5, True, "101"])
def test_config_refuses_invalid_grid_sizes_with_the_range(grid_size):
    with pytest.raises(ValueError, match=r"grid_size must be an integer >= 2"):
        OnlineConfig(grid_size=grid_size)


def test_database_with_mixed_joints_or_rates_is_rejected(db):
    import copy

    _, database = db
    a, b = database["squat"], copy.deepcopy(database["stoop"])
    b.joint_names = ("arm_flex_r", "knee_angle_r")
    with pytest.raises(ValueError, match="joint sets"):
        MotionPredictor([a, b])
    c = copy.deepcopy(database["stoop"])
    c.rate = 50.0
    with pytest.raises(ValueError, match="sampling rates"):
        MotionPredictor([a, c])


def test_stream_stopping_mid_motion_returns_to_idle(db):
    _, database = db
    Y, start, n = played(database["squat"], 1.0, rest_before=40, rest_after=0)
    half = start + n // 2
    frozen = torch.cat([Y[:half], Y[half - 1 : half].expand(int(1.6 * n), -1)])
    with torch.no_grad():
        out = MotionPredictor(database).run(frozen[None])
    assert bool(out.active[0, half])
    assert not bool(out.active[0, -1])  # dropped after max_duration_factor * T_nom
    assert bool(out.ended[0].any())


def test_live_wrapper_equals_run(db):
    _, database = db
    pred = MotionPredictor(database)
    Y, _, _ = played(database["stoop"], 1.1, rest_before=40, rest_after=0)
    Y = Y[:200]
    with torch.no_grad():
        ref = pred.run(Y[None])
    live = LiveMotionPredictor(pred)
    for t in range(len(Y)):
        out = live.push(Y[t])
        nan_equal(out.phase, ref.phase[0, t])
        nan_equal(out.mean, ref.mean[0, t])
    assert live.active
    dist = live.predict(torch.linspace(0, 0.5, 6))
    assert dist.event_shape == (12,) and bool(torch.isfinite(dist.mean).all())


def test_predicted_distribution_of_the_remaining_motion(db):
    _, database = db
    pred = MotionPredictor(database)
    Y, start, n = played(database["squat"], 1.0, rest_before=40, rest_after=0, noise=0.1)
    with torch.no_grad():
        _, state = pred.run(Y[None, : start + n // 2], return_state=True)
        ahead, dist = pred.predict_remaining(state, n_points=20)
    assert ahead.shape == (1, 20) and dist.event_shape == (40,)
    truth_idx = (start + n // 2 - 1 + ahead[0] * database.rate).round().long().clamp(max=len(Y) - 1)
    err = (dist.mean.view(20, 2) - Y[truth_idx]).abs().mean()
    assert float(err) < 10.0  # degrees, on the model's own mean played at nominal speed
    assert bool((dist.variance > 0).all())


@pytest.mark.parametrize("phase", ["iekf_paper", "belief"])
def test_gradients_reach_q_rho_and_gamma(db, phase):
    """Q is the IEKF's (the belief has none): rho and gamma get gradients either way."""
    _, database = db
    cfg = OnlineConfig(onset="soft_dtw", gamma=50.0, iekf_max_iter=20, phase=phase)
    pred = MotionPredictor(database, cfg)
    Y, start, n = played(database["squat"], 1.0, rest_before=40, rest_after=0, noise=0.5)
    Y = Y[: start + n // 2]
    out = pred.run(Y[None])
    act = out.active[0]
    assert bool(act.any())
    h = int(round(cfg.horizon * database.rate))
    idx = torch.nonzero(act).flatten()
    idx = idx[idx + h < len(Y)]
    target = Y[idx + h]
    loss = ((out.mean[0, idx] - target) ** 2 / out.std[0, idx] ** 2 + 2 * out.std[0, idx].log()).mean()
    loss.backward()
    params = (pred.params.raw_conditioning_noise, pred.params.raw_gamma)
    for p in params + ((pred.params.raw_process_noise,) if phase == "iekf_paper" else ()):
        assert p.grad is not None and bool(torch.isfinite(p.grad)) and float(p.grad) != 0.0


def test_state_memory_is_constant_on_a_long_stream(db):
    _, database = db
    pred = MotionPredictor(database, OnlineConfig(onset_rows="spring"))
    Y, _, _ = played(database["stoop"], 1.2, rest_before=60, rest_after=60)
    stream = Y.repeat(int(math.ceil(3000 / len(Y))), 1)[:3000]
    state = pred.initial_state(1)
    sizes = [t.numel() for t in state]
    n_motions = 0
    with torch.no_grad():
        for t in range(len(stream)):
            out, state = pred.step(stream[t : t + 1], state)
            n_motions += int(out.detected[0])
            assert [x.numel() for x in state] == sizes
    assert n_motions >= 3
    assert isinstance(state, PredictorState)


def test_large_batch_onset_rows_are_pure_and_equal_per_stream(db, monkeypatch):
    """The large-batch onset path (only the idle streams' rows updated, the rows of ended motions reset in the
    step's own copy): the input state is never modified and every stream gets its single-stream outputs."""
    from torchmotion.functional import streaming_dtw

    monkeypatch.setattr(streaming_dtw, "_MANY_CELLS", 0)
    _, database = db
    Y1, _, _ = played(database["squat"], 1.0, rest_before=40, rest_after=30, seed=1)
    Y2, _, _ = played(database["stoop"], 0.9, rest_before=120, rest_after=10, seed=2)
    T = min(len(Y1) - 5, len(Y2))
    still = Y1[:1].expand(T, -1) + 0.3 * torch.randn(T, Y1.shape[1], generator=torch.Generator().manual_seed(3),
                                                     dtype=Y1.dtype)  # never moves: always an idle stream
    Y = torch.stack([Y1[:T], Y2[:T], Y1[5:][:T], still])
    pred = MotionPredictor(database)
    ends_while_others_idle = 0
    with torch.no_grad():
        state, outs = pred.initial_state(4), []
        for t in range(T):
            before = [x.clone() for x in state]
            out, new = pred.step(Y[:, t], state)
            for field, x, y in zip(state._fields, state, before):
                nan_equal(x, y, rtol=0, atol=0, msg=lambda m, f=field: f"step modified the input state's {f}: {m}")
            ends_while_others_idle += int(bool(out.ended.any()))
            outs.append(out)
            state = new
        for b in range(4):
            single = pred.run(Y[b : b + 1])
            for field, x, y in zip(out._fields, zip(*outs), single):
                nan_equal(torch.stack(x, 1)[b : b + 1], y, msg=lambda m, f=field: f"{f}: {m}")
    assert ends_while_others_idle > 0  # the in-place reset of the step's own rows was exercised


def test_large_batch_conditions_only_the_pairs_that_need_it(db, monkeypatch):
    """In a batch of 36 streams moving together the conditioning takes the (stream, model) pairs that need it
    (gathered) instead of the masked batch; every stream still gets exactly its single-stream outputs."""
    import torchmotion.online.motion as module

    _, database = db
    Y1, _, _ = played(database["squat"], 1.0, rest_before=40, rest_after=0, seed=1)
    Y2, _, _ = played(database["stoop"], 0.9, rest_before=40, rest_after=0, seed=2)
    T = min(len(Y1), len(Y2)) - 10
    Y = torch.stack([(Y1 if b % 2 else Y2)[5 - b % 6 : 5 - b % 6 + T] for b in range(36)])
    calls = []
    original = module.condition_pairs
    monkeypatch.setattr(module, "condition_pairs", lambda *a: calls.append(a[-1].numel()) or original(*a))
    pred = MotionPredictor(database)
    with torch.no_grad():
        batched = pred.run(Y)
        assert calls and min(calls) < 36 * len(database.names)  # often only a few pairs
        for b in (0, 7, 35):
            single = pred.run(Y[b : b + 1])
            for field, x, y in zip(batched._fields, batched, single):
                nan_equal(x[b : b + 1], y, msg=lambda m, f=field: f"{f}: {m}")
    assert bool(batched.active.any(1).all())  # every stream followed a motion


@pytest.mark.parametrize("onset", ["dtw", "soft_dtw"])
def test_float32_stream_a_week_old_decides_as_a_fresh_one(db, onset):
    """Past 2**24 samples (46.6 h at 100 Hz) float32 no longer holds an absolute sample index: the onset clocks are
    float64 and every time since the onset a float64 difference, so a float32 predictor a week into its stream
    decides and predicts exactly as a fresh one, its onsets shifted by the samples already seen."""
    _, database = db
    config = OnlineConfig(onset=onset, onset_rows="window" if onset == "soft_dtw" else "staggered")
    pred = MotionPredictor(database, config, dtype=torch.float32)
    Y = played(database["squat"], 1.1)[0].float()[None]
    shift = 30 * 2_000_000  # 6e7 samples, 7 days at 100 Hz: a multiple of the window keeps the rule's phase
    fresh = pred.initial_state(1)
    late = fresh._replace(clock=fresh.clock + shift, count=fresh.count + shift, min_start=fresh.min_start + shift)
    with torch.no_grad():
        a, b = pred.run(Y, fresh), pred.run(Y, late)
    assert bool(a.detected.any()) and bool(a.ended.any())
    active = a.active
    assert torch.equal(b.active, active)
    assert torch.equal(b.onset[active], a.onset[active] + shift)
    assert b.onset_time.dtype == torch.float64
    assert torch.equal(b.onset_time[active], a.onset_time[active] + shift)
    for name in ("phase", "speed", "log_posterior", "selected", "mean", "std", "nis", "detected", "ended"):
        nan_equal(getattr(b, name), getattr(a, name), rtol=0, atol=0)


@pytest.mark.parametrize("field, value, allowed", [
    ("q_deg", float("nan"), "> 0"), ("q_deg", -8.0, "> 0"), ("max_duration_factor", float("inf"), "> 0"),
    ("gamma", float("nan"), "> 0"), ("initial_speed", 0.0, "> 0"), ("iekf_tol", -1e-6, ">= 0"),
    ("horizon", -0.25, ">= 0"), ("r1_fraction", 1.0, "< 1"), ("r2_fraction", float("nan"), ""),
    ("end_phase", 1.5, r"in \(0, 1\]"), ("end_phase", 0.0, r"in \(0, 1\]"), ("noise_scale", "1", "> 0"),
    ("process_noise", True, "> 0"),
])
def test_config_refuses_numbers_outside_their_range_and_names_it(field, value, allowed):
    with pytest.raises(ValueError, match=rf"OnlineConfig\.{field} must be a finite number ?{allowed}, got"):
        OnlineConfig(**{field: value})


@pytest.mark.parametrize("field, value", [("window", 2.5), ("every", 0), ("max_intent_obs", True),
                                          ("mhe_horizon", "10")])
def test_config_refuses_counts_that_are_not_positive_integers(field, value):
    with pytest.raises(ValueError, match=rf"OnlineConfig\.{field} must be a positive integer"):
        OnlineConfig(**{field: value})


def test_config_accepts_the_edges_of_its_ranges():
    OnlineConfig(iekf_tol=0.0, horizon=0.0, r1_fraction=-1.0, r2_fraction=-0.1, end_phase=1.0, q_deg=1e-3)
