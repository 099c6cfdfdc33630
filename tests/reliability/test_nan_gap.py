"""A motion whose data stop (NaN samples for 20 s from mid-motion) ends at the timeout in stream time, flagged
``timed_out``; the stream idles through the rest of the gap and finds the next motion once data return. The same in
batches of 1, 3 and 300 streams (the large batch takes the gathered and compacted paths: most of its streams idle),
where every other stream gets what its own run gives."""

from __future__ import annotations

import pytest
import torch

from tests.online.helpers import paper_like_database
from torchmotion.online import MotionPredictor

GAP = 2000  # 20 s at 100 Hz


@pytest.fixture(scope="module")
def db():
    return paper_like_database("ppca")[1]


def played(model, speed: float, rest_before: int, rest_after: int, seed: int) -> torch.Tensor:
    """The model's mean at ``speed`` times its nominal pace between two rests, plus 0.3 deg white noise (T, D)."""
    n = int(round(float(model.duration) / speed * model.rate))
    mean = model.mean(torch.linspace(0, 1, n + 1, dtype=torch.float64))
    Y = torch.cat([mean[:1].expand(rest_before, -1), mean, mean[-1:].expand(rest_after, -1)])
    g = torch.Generator().manual_seed(seed)
    return Y + 0.3 * torch.randn(Y.shape, generator=g, dtype=torch.float64)


def streams(db) -> dict[str, torch.Tensor]:
    """The gapped stream (a squat cut at half its motion by 20 s of NaN, then a whole squat) and three others of
    the same length: a squat, a stoop, a rest."""
    squat = db["squat"]
    first = played(squat, 1.0, 60, 0, seed=1)
    cut = 60 + (len(first) - 60) // 2
    gapped = torch.cat([first[:cut], torch.full((GAP, 2), float("nan"), dtype=torch.float64),
                        played(squat, 1.0, 60, 80, seed=2)])
    T = len(gapped)
    other = played(db["stoop"], 0.9, 300, 0, seed=3)
    squat2 = played(squat, 1.1, 1200, 0, seed=4)
    rest = squat.mean(torch.zeros(1, dtype=torch.float64)) + 0.3 * torch.randn(T, 2, dtype=torch.float64,
                                                                              generator=torch.Generator().manual_seed(5))
    fill = lambda Y: torch.cat([Y, Y[-1:].expand(T - len(Y), -1)])  # noqa: E731
    return {"gapped": gapped, "squat": fill(squat2), "stoop": fill(other), "rest": rest, "cut": cut}


def same(a: torch.Tensor, b: torch.Tensor, what: str) -> None:
    if a.is_floating_point():
        torch.testing.assert_close(a, b, equal_nan=True, msg=lambda m: f"{what}: {m}")
    else:
        assert torch.equal(a, b), what


def check_gap_ends_motion(db, out, cut: int) -> None:
    """Stream ``out`` (fields (T, ...)): the motion running at ``cut`` ends inside the gap, at the first sample past
    ``max_duration_factor T_nom`` of its selected model after its onset (skipped samples count); flagged timed out
    and not valid; idle from there to the data's return; the next squat is found and ends by its phase."""
    pred = MotionPredictor(db)
    valid = out.valid_sample
    assert not bool(valid[cut : cut + GAP].any()) and bool(valid[cut + GAP :].all())
    assert bool(out.active[cut - 1]) and bool(out.active[cut])  # inside the motion when the data stop
    onset, selected = int(out.onset[cut]), int(out.selected[cut])
    limit = pred.config.max_duration_factor * float(db[pred.names[selected]].duration)
    t = torch.arange(len(valid), dtype=torch.float64)
    expected_end = int(torch.nonzero(((t - onset) / db.rate > limit) & (t >= cut)).flatten()[0])
    assert cut < expected_end < cut + GAP
    ends = torch.nonzero(out.ended).flatten().tolist()
    assert expected_end in ends, (expected_end, ends)
    assert bool(out.timed_out[expected_end]) and not bool(valid[expected_end])
    assert bool(out.active[cut:expected_end + 1].all())  # (the sample that ends a motion belongs to it)
    phase = out.phase[cut:expected_end + 1]
    assert bool(torch.isfinite(phase).all()) and bool(((phase >= 0) & (phase <= 1)).all())
    assert not bool(out.active[expected_end + 1 : cut + GAP].any())  # idle until the data return
    assert bool(out.selected[expected_end + 1 : cut + GAP].eq(-1).all())
    assert bool(torch.isnan(out.phase[expected_end + 1 : cut + GAP]).all())
    after = torch.nonzero(out.detected[cut + GAP :]).flatten()
    assert len(after) >= 1  # the next motion, after the gap
    later_ends = [e for e in ends if e > cut + GAP]
    assert later_ends and not bool(out.timed_out[later_ends[0]])  # it ends at its end phase
    assert not bool(out.timed_out[[e for e in ends if e != expected_end]].any())
    assert bool((out.timed_out <= out.ended).all())


@pytest.fixture(scope="module")
def single_runs(db):
    data = streams(db)
    pred = MotionPredictor(db)
    with torch.no_grad():
        runs = {name: pred.run(data[name][None]) for name in ("gapped", "squat", "stoop", "rest")}
    return data, runs


def test_nan_gap_ends_the_motion_at_the_timeout_in_stream_time(db, single_runs):
    data, runs = single_runs
    out = type(runs["gapped"])(*(x[0] for x in runs["gapped"]))
    check_gap_ends_motion(db, out, data["cut"])


def test_live_predictor_times_out_in_a_gap_and_finds_the_next_motion(db, single_runs):
    """LiveMotionPredictor (inference_mode, one sample at a time) gives the run's outputs."""
    from torchmotion.online import LiveMotionPredictor

    data, runs = single_runs
    live = LiveMotionPredictor(MotionPredictor(db))
    outs = [live.push(y) for y in data["gapped"]]
    for field, want in zip(runs["gapped"]._fields, runs["gapped"]):
        same(torch.stack([getattr(o, field) for o in outs]), want[0], field)


@pytest.mark.parametrize("batch", [3, 300])
def test_nan_gap_in_a_batch_leaves_other_streams_as_their_own_runs(db, single_runs, batch):
    data, runs = single_runs
    if batch == 3:
        names = ["squat", "gapped", "stoop"]
    else:  # 40 streams in motions, 260 at rest: the large batch's compacted paths (most streams idle)
        names = ["gapped"] + ["squat", "stoop"] * 20 + ["rest"] * 259
        names = names[:batch]
    Y = torch.stack([data[name] for name in names])
    with torch.no_grad():
        out = MotionPredictor(db).run(Y)
    for b in (0, 1, 2, batch - 1):  # (every kind of stream)
        name = names[b]
        for field, x, want in zip(out._fields, out, runs[name]):
            same(x[b : b + 1], want, f"stream {b} ({name}) {field}")
    g = names.index("gapped")
    check_gap_ends_motion(db, type(out)(*(x[g] for x in out)), data["cut"])
