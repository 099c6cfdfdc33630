"""Calibrating the forecast's bands on a held-out subject, through the predictor (the ``calibrate:`` block).

The target is the one the report scores: raw streams of a subject the models never saw, played through
:class:`~torchmotion.online.MotionPredictor` (onset, phase belief, intent, conditioning as they run), the forecast
of the rest of the motion made when the selected model's progress reaches each calibration level, against what
the subject then did. Per outer fold the evaluation learns on the training subjects minus one, plays that inner
subject's streams, fits the band parameter (:mod:`torchmotion.online.bands`) on them and applies it to the outer
fold's held-out subject, which is never seen by the fit.

The fit is shared across motion classes (one parameter for every model: per-class scales bias nothing here, since
the bands do not enter intent, but they would fit on a few instances each). Per knot ``p`` (the calibration
levels), the scale ``a`` and the growth ``b`` minimise the weighted squared coverage error over the nominal levels
(summed over thirds of the horizon when ``b`` is fitted),

.. math::

    \\sum_q w_q \\,(\\mathrm{cover}_q(a, b) - q)^2,\\qquad
    \\mathrm{cover}_q = \\tfrac1N \\#\\{|e| \\le z_q \\sqrt{a^2 (1 + b\\tau)^2 V_w + V_b}\\},

over the elements ``e`` of the instances at that knot, ``V_w`` the forecast components' mean variance and ``V_b``
the spread of their means (the mixture over the belief's points; 0 without the belief). Fast path: for a given
``b`` an element is inside the ``q`` band exactly when ``a >= a_q = sqrt(max(0, e^2 / z_q^2 - V_b) / g)``, so
sorting the ``a_q`` gives every coverage on the whole ``a`` grid at once (one sort per ``b`` and ``q``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchmotion.evaluation import baselines as B
from torchmotion.evaluation import metrics as M

__all__ = ["ForecastSamples", "forecast_samples", "select_samples", "coverage_grid", "fit_bands", "DEFAULT_SCALES",
           "DEFAULT_GROWTHS"]

#: the scale grid (std multipliers) and the growth grid (per second ahead) of the fit
DEFAULT_SCALES = tuple(float(x) for x in torch.exp(torch.linspace(math.log(0.25), math.log(20.0), 401)))
DEFAULT_GROWTHS = tuple(round(0.1 * i, 1) for i in range(41))


@dataclass
class ForecastSamples:
    """The forecast elements of one calibration run, flattened over instances, samples and joints.

    Shape:
        every field (N,).
    """

    error: torch.Tensor  # |truth - mixture mean|
    within: torch.Tensor  # V_w: the components' weighted mean variance
    between: torch.Tensor  # V_b: the weighted variance of the components' means
    ahead: torch.Tensor  # seconds after the last observation
    level: torch.Tensor  # the calibration level (progress) at which the forecast was made

    @staticmethod
    def cat(parts: list["ForecastSamples"]) -> "ForecastSamples":
        empty = torch.zeros(0, dtype=torch.float64)
        return ForecastSamples(*(torch.cat([getattr(p, f) for p in parts]) if parts else empty
                                 for f in ("error", "within", "between", "ahead", "level")))

    def __len__(self) -> int:
        return int(self.error.numel())


def _components(model, snap, rate: float):
    """Mean, ``V_w`` and ``V_b`` of the predictor's forecast of the remainder (as
    :func:`torchmotion.evaluation.instances.forecast_mean_std`, before the bands). Shape: -> 3 x (L, D)."""
    from torchmotion.evaluation.instances import conditioned_model

    t, duration = snap["t"], float(model.duration)
    phases = B.future_phases(snap["onset_time"], t, snap["speed"], duration, rate)
    cm = conditioned_model(model, snap)
    points = snap.get("belief_points")
    if not points:
        mean, sd = B.predictive_mean_std(cm, phases)
        return mean.double(), (sd * sd).double(), torch.zeros_like(mean, dtype=torch.float64)
    k = torch.arange(t + 1, t + 1 + phases.shape[0], dtype=torch.float64)
    mean = second = within = torch.zeros(phases.shape[0], cm.n_joints, dtype=torch.float64)
    for origin, speed, weight in zip(points["origin"], points["speed"], points["weight"]):
        m, sd = B.predictive_mean_std(cm, (speed * (k - origin) / rate / duration).clamp(0.0, 1.0))
        m, v = m.double(), (sd * sd).double()
        mean, second, within = mean + weight * m, second + weight * m * m, within + weight * v
    return mean, within, (second - mean * mean).clamp_min(0.0)


def forecast_samples(db, streams, outputs, levels, rate: float, onset_tolerance: int, end_slack: int) -> ForecastSamples:
    """The forecast elements of every registered instance of the predictor's run over ``streams`` (the same
    registration as the evaluation's: matched onset, the level reached before the labelled end plus slack)."""
    parts = []
    for stream, out in zip(streams, outputs):
        Y = stream.values.to(torch.float64)
        detections = [int(out["onset"][t]) for t in torch.nonzero(out["detected"]).reshape(-1).tolist()]
        matched = M.match_onsets(detections, [(s, e) for s, e, _ in stream.segments], onset_tolerance)
        for (start, end, _), det in zip(stream.segments, matched):
            for level in levels:
                snap = None if det is None else out["snapshots"].get((det, float(level)))
                if snap is None or not snap["t"] < end + end_slack:
                    continue
                mean, within, between = _components(db.models[snap["selected"]], snap, rate)
                truth = Y[snap["t"] + 1 : end]
                L = min(truth.shape[0], mean.shape[0])
                if not L:
                    continue
                D = mean.shape[-1]
                ahead = (torch.arange(1, L + 1, dtype=torch.float64) / rate)[:, None].expand(L, D)
                parts.append(ForecastSamples((truth[:L] - mean[:L]).abs().reshape(-1), within[:L].reshape(-1),
                                             between[:L].reshape(-1), ahead.reshape(-1),
                                             torch.full((L * D,), float(level), dtype=torch.float64)))
    return ForecastSamples.cat(parts)


def select_samples(samples: ForecastSamples, mask: torch.Tensor) -> ForecastSamples:
    return ForecastSamples(*(getattr(samples, f)[mask] for f in ("error", "within", "between", "ahead", "level")))


def coverage_grid(samples: ForecastSamples, scales, growth: float, nominal) -> torch.Tensor:
    """Share of the elements inside the ``q`` band for every scale of ``scales`` at one ``growth`` (fast path).

    Shape:
        scales (S,), nominal (Q,) -> (S, Q).
    """
    a = torch.as_tensor(scales, dtype=torch.float64)
    g = ((1.0 + growth * samples.ahead) ** 2 * samples.within).clamp_min(torch.finfo(torch.float64).tiny)
    out = torch.empty(a.numel(), len(nominal), dtype=torch.float64)
    for j, q in enumerate(nominal):
        z = M.z_two_sided(q)
        need = ((samples.error / z) ** 2 - samples.between).clamp_min(0.0).div(g).sqrt()
        out[:, j] = torch.searchsorted(need.sort().values, a, right=True).double() / max(len(samples), 1)
    return out


def fit_bands(samples: ForecastSamples, knots, nominal=(0.5, 0.8, 0.95), weights=(1.0, 1.0, 4.0),
              scales=DEFAULT_SCALES, growths=DEFAULT_GROWTHS, min_elements: int = 1, horizon_bins: int = 3):
    """The band parameter ``(knots, scale, growth)`` fitted on ``samples`` (one ``(a, b)`` per knot, from the
    elements forecast at that level; see the module docstring).

    Args:
        samples: from :func:`forecast_samples`, the calibration levels equal to ``knots``.
        knots: progress levels (strictly increasing in (0, 1)).
        nominal, weights: the nominal levels whose coverage the fit matches and their weights (default 95 % four
            times: its target window, 92-97 %, is half as wide as the others' ±5 points).
        scales, growths: the grids of ``a`` and ``b`` (``growths=(0.0,)``: a scale per knot only).
        min_elements: a knot with fewer elements takes the fit of all the elements pooled.
        horizon_bins: with several growths, the loss is summed over this many horizon bins of equal counts (the
            growth is identified by how the coverage changes with the horizon); one growth: pooled coverage.

    Returns:
        Three tuples of floats, for ``OnlineConfig(band_knots=..., band_scale=..., band_growth=...)``.
    """
    if len(nominal) != len(weights) or not nominal:
        raise ValueError(f"fit_bands: nominal {nominal!r} and weights {weights!r} must be non-empty, same length")
    if not len(samples):
        raise ValueError("fit_bands: no forecast elements to calibrate on (no instance was registered)")
    target = torch.tensor([float(q) for q in nominal], dtype=torch.float64)
    w = torch.tensor([float(x) for x in weights], dtype=torch.float64)

    def best(sub: ForecastSamples) -> tuple[float, float]:
        # with a growth to fit, coverage pooled over the horizon cannot tell a wider band now from one that widens
        # later: the loss sums over the horizon's thirds (equal counts), which can
        parts = [sub]
        if len(growths) > 1 and horizon_bins > 1:
            edges = torch.quantile(sub.ahead, torch.linspace(0, 1, horizon_bins + 1, dtype=torch.float64)[1:-1])
            bins = torch.bucketize(sub.ahead, edges)
            parts = [select_samples(sub, bins == i) for i in range(horizon_bins)]
            parts = [p for p in parts if len(p)]
        top = (math.inf, 1.0, 0.0)
        for b in growths:
            loss = sum((w * (coverage_grid(p, scales, float(b), nominal) - target) ** 2).sum(-1) for p in parts)
            i = int(torch.argmin(loss))  # the smallest scale of equal losses (argmin keeps the first)
            if float(loss[i]) < top[0] - 1e-12:
                top = (float(loss[i]), float(scales[i]), float(b))
        return top[1], top[2]

    pooled = None
    scale, growth = [], []
    for k in knots:
        sub = select_samples(samples, (samples.level - float(k)).abs() < 1e-9)
        if len(sub) < max(1, int(min_elements)):
            pooled = pooled or best(samples)
            a, b = pooled
        else:
            a, b = best(sub)
        scale.append(a)
        growth.append(b)
    return tuple(float(k) for k in knots), tuple(scale), tuple(growth)
