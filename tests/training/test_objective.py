"""The tuning objective is a scan of the shipped step: its gradients are the step's (finite differences), and its
speed, posterior and forecast at the end of a prefix are ``MotionPredictor.run``'s on the same samples."""

from __future__ import annotations

import copy
import math

import pytest
import torch

from tests.online.helpers import paper_like_database
from torchmotion.online import MotionPredictor, OnlineConfig
from torchmotion.online.params import PARAMETER_NAMES
from torchmotion.training.objective import episode_loss, onset_state, run_episode
from torchmotion.training.pairs import PairDataset, collate_pairs


@pytest.fixture(scope="module")
def setup():
    data, db = paper_like_database("ppca")
    db = copy.deepcopy(db).double()  # (nn.Module.double converts in place: not the shared cached one)
    index = {n: k for k, n in enumerate(db.names)}
    demos = [(d.values.double(), index[d.label], data.rate)
             for label in db.names for d in data.demonstrations(label=label)[:1]]
    return data, db, demos


def _episode(demos, progress):
    pairs = PairDataset(demos, progress=progress)
    return collate_pairs([pairs[i] for i in range(len(pairs))])


def _loss(pred, ep):
    return episode_loss(run_episode(pred, ep, max_future=20))[0]


@pytest.mark.parametrize("phase", ["belief", "iekf_paper"])
def test_gradients_equal_central_finite_differences(setup, phase):
    """float64: every parameter's gradient through the scan of the step equals a central difference in its raw
    value (the IEKF's table fixed point and the belief included); the parameters that the configuration does not
    use have zero gradient both ways."""
    _, db, demos = setup
    ep = _episode(demos, (0.35,))  # one squat, one stoop: both prefixes cross several 5 % marks
    pred = MotionPredictor(db, OnlineConfig(phase=phase))
    loss = _loss(pred, ep)
    loss.backward()
    used = {"belief": {"conditioning_noise", "initial_variance", "observation_noise_scale", "belief_obs_weight"},
            "iekf_paper": {"process_noise", "noise_scale", "conditioning_noise", "initial_variance",
                           "observation_noise_scale"}}[phase]
    h = 1e-5
    for name in PARAMETER_NAMES:
        raw = getattr(pred.params, f"raw_{name}")
        grad = 0.0 if raw.grad is None else float(raw.grad)
        with torch.no_grad():
            x0 = raw.clone()
            raw.copy_(x0 + h)
            up = float(_loss(pred, ep))
            raw.copy_(x0 - h)
            down = float(_loss(pred, ep))
            raw.copy_(x0)
        fd = (up - down) / (2 * h)
        if name in used:
            assert grad != 0.0, name
            assert grad == pytest.approx(fd, rel=1e-4, abs=1e-8), (name, grad, fd)
        else:
            assert grad == 0.0 and fd == 0.0, (name, grad, fd)


def test_end_of_prefix_equals_predictor_run(setup):
    """Prefixes of different lengths in one padded batch: each pair's speed, posterior, conditioned model and
    forecast after its last sample are those of ``MotionPredictor.run`` over that prefix alone."""
    _, db, demos = setup
    ep = _episode(demos, (0.3, 0.6))
    assert ep.mask.sum(1).unique().numel() > 1  # the padding is exercised
    pred = MotionPredictor(db)
    with torch.no_grad():
        result = run_episode(pred, ep)
        for b in range(ep.y.shape[0]):
            n = int(ep.mask[b].sum())
            _, state = pred.run(ep.y[b:b + 1, :n], state=onset_state(pred, 1), return_state=True)
            assert torch.allclose(result.speed[b], state.speed[0], rtol=1e-10, atol=1e-12)
            assert torch.allclose(result.log_posterior[b], state.log_posterior[0], rtol=1e-10, atol=1e-12)
            assert torch.allclose(result.state.mu[b], state.mu[0], rtol=1e-10, atol=1e-10)
            f = ep.future_mask[b]
            ahead = ep.t_future[b, f] - ep.t[b, n - 1]
            dist = pred.predict(state, ahead)
            assert torch.allclose(result.mean[b, f], dist.mean.view(-1, ep.y.shape[-1]), rtol=1e-10, atol=1e-9)
            assert torch.allclose(result.std[b, f], dist.variance.sqrt().view(-1, ep.y.shape[-1]), rtol=1e-10,
                                  atol=1e-9)
            truth = ep.y_future[b, f]
            pick = torch.linspace(0, f.sum() - 1, min(50, int(f.sum()))).round().long()
            want = -pred.predict(state, ahead[pick]).log_prob(truth[pick].reshape(1, -1))[0] / truth[pick].numel()
            assert float(result.nlpd[b]) == pytest.approx(float(want), rel=1e-10)


def test_cross_entropy_is_bounded_and_the_rate_is_checked(setup):
    _, db, demos = setup
    pred = MotionPredictor(db)
    ep = _episode(demos, (0.5,))
    wrong = ep.label.flip(0) if bool((ep.label.flip(0) != ep.label).all()) else 1 - ep.label
    ep.label = wrong
    with torch.no_grad():
        result = run_episode(pred, ep, eps=0.05)
    assert bool((result.cross_entropy <= -math.log(0.05) + 1e-12).all())
    assert float(result.cross_entropy.max()) > 1.0  # the wrong label is penalised
    strided = collate_pairs([PairDataset(demos, progress=(0.5,), stride=2)[0]])
    with pytest.raises(ValueError, match="stride"):
        run_episode(pred, strided)


def test_stream_start_detects_the_onset_and_gamma_gets_a_gradient(setup):
    """From the lead-in on, the soft-DTW onset starts the motion and gradients reach gamma through it."""
    data, db, _ = setup
    index = {n: k for k, n in enumerate(db.names)}
    rec = next(r for r in data.recordings if r.segments and r.segments[0].start >= 60
               and r.segments[0].label in index)
    seg = rec.segments[0]
    demo = (rec.values[seg.start:seg.end].double(), index[seg.label], rec.rate,
            rec.values[seg.start - 60:seg.start].double())
    ep = collate_pairs([PairDataset([demo], progress=(0.5,))[0]])
    pred = MotionPredictor(db, OnlineConfig(onset="soft_dtw", gamma=50.0))
    result = run_episode(pred, ep, start="stream")
    assert bool(result.active.all())
    episode_loss(result)[0].backward()
    grad = pred.params.raw_gamma.grad
    assert grad is not None and math.isfinite(float(grad)) and float(grad) != 0.0


def test_float32_predictor_runs_and_gets_finite_gradients(setup):
    _, db, demos = setup
    pred = MotionPredictor(copy.deepcopy(db).float(), OnlineConfig())
    ep = _episode(demos, (0.3,))
    result = run_episode(pred, ep, max_future=10)
    loss = episode_loss(result)[0]
    assert loss.dtype == torch.float32 and bool(torch.isfinite(loss))
    loss.backward()
    grad = pred.params.raw_observation_noise_scale.grad
    assert grad is not None and math.isfinite(float(grad)) and float(grad) != 0.0
