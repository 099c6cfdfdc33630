"""IV-A, IV-C and IV-D from the outputs of one predictor run over a fold's held-out streams.

Per labelled demonstration the detected onset is matched (:func:`metrics.match_onsets`). For each progress level
``p`` the instance is *registered* at the first sample of the motion that began at the matched onset at which the
selected model's phase has reached ``p`` (recorded while the predictor runs, see
:func:`~torchmotion.evaluation.experiments.run_streams`), if that is before the labelled end plus ``end_slack``; the instance is an onset failure when the demonstration's onset was missed and an IEKF failure
when the phase never got there. At a registered instance:

* intent: the selected model against the label; the nearest-neighbour DTW baseline on the same prefix;
* prediction from the next sample on (the last conditioning is at ``p`` itself): the framework (the running
  predictor's own conditioned latent distribution of the selected model, kept at that step, eq. 4 at the phases
  its estimated speed gives), the unconditioned mean at those phases, and the last observation held;
* the oracle (true model, true phases, conditioned at the true 5 % crossings) is scored on *every* demonstration,
  registered or not, because it needs neither onset nor phase estimation.
"""

from __future__ import annotations

import time

import torch

from torchmotion.evaluation import baselines as B
from torchmotion.evaluation import metrics as M

__all__ = ["evaluate_streams", "conditioned_model", "forecast_mean_std"]


def _process_noise(ocfg) -> float:
    """``rho_cond^2`` of the conditioning's constant process model (OnlineConfig.conditioning_noise)."""
    return float(ocfg.conditioning_noise)


def evaluate_streams(state, kind: str, fold, db, outputs: list[dict], ocfg) -> None:
    ev = state.cfg["evaluation"]
    levels = [float(x) for x in ev["levels"]]
    tol, slack = int(ev["onset_tolerance"]), int(ev["end_slack"])
    rate = float(state.info["rate"])
    names = list(db.names)
    rho2 = _process_noise(ocfg)
    bands = (ocfg.band_knots, ocfg.band_scale, ocfg.band_growth)
    every = float(getattr(ocfg, "conditioning_every", 0.05))
    demos, demo_labels = [], []
    for label, ds in fold.train.items():
        demos += list(ds)
        demo_labels += [label] * len(ds)
    onsets = state.onset.setdefault(kind, [])
    records = state.instances.setdefault(kind, [])
    for stream, out in zip(fold.streams, outputs):
        Y = stream.values.to(torch.float64)
        # the onset reported at each detection (a motion may start right where the previous one ended, so
        # rising edges of "active" alone could miss it)
        detections = [int(out["onset"][t]) for t in torch.nonzero(out["detected"]).reshape(-1).tolist()]
        segs = [(s, e) for s, e, _ in stream.segments]
        onsets.append(M.onset_counts(detections, segs, tol))
        matched = M.match_onsets(detections, segs, tol)
        for k, ((start, end, label), det) in enumerate(zip(stream.segments, matched)):
            true_phase = stream.true_phase(k)
            for level in levels:
                rec = {"fold": fold.name, "trial": stream.trial, "segment": k, "label": label, "level": level,
                       "onset_true": start, "onset_detected": det}
                t0 = time.perf_counter()
                rec["oracle"] = _oracle(db, names, label, Y[start:end], true_phase, level, rho2, every)
                state.time(kind, "oracle_conditioning_and_prediction", time.perf_counter() - t0)
                snap = None if det is None else out["snapshots"].get((det, level))
                if snap is not None and not snap["t"] < end + slack:
                    snap = None  # reached the level only long after the labelled end: not this motion's phase
                t = None if snap is None else snap["t"]
                if det is None:
                    rec["status"] = M.ONSET_FAILURE
                elif t is None:
                    rec["status"] = M.IEKF_FAILURE
                else:
                    rec["status"] = M.REGISTERED
                    sel = snap["selected"]
                    rec.update(t=t, selected=names[sel], correct=names[sel] == label, motion_start=snap["onset_time"],
                               posterior=torch.softmax(snap["log_posterior"].double(), -1).tolist())
                    _predict(state, kind, rec, db.models[sel], snap, Y, end, rate, bands)
                    if "nn_dtw" in ev["baselines"]:
                        t0 = time.perf_counter()
                        nn = B.nearest_neighbour_intent(Y[det : t + 1], demos, demo_labels,
                                                        int(ev.get("dtw_downsample", 1)))
                        state.time(kind, "nn_dtw_intent", time.perf_counter() - t0)
                        rec["nn_dtw"] = nn == label
                records.append(rec)
            _maybe_example(state, kind, fold, stream, k, out, db, names, matched[k], rate, bands)


def conditioned_model(model, snap):
    """The selected model with the predictor's conditioned latent distribution (padding dimensions dropped)."""
    m = model.prior_mean.shape[-1]
    dtype = model.prior_mean.dtype
    return model.with_prior(snap["mu"][:m].to(dtype), snap["Sigma"][:m, :m].to(dtype))


def forecast_mean_std(model, snap, rate: float, bands=None):
    """The running predictor's forecast of the rest of the motion from a snapshot: mean and std per sample from the
    sample after ``snap["t"]`` on (the mixture over the belief's points, moment-matched, with the phase belief),
    each component widened by the band parameter ``bands = (knots, scale, growth)`` (None or no knots: the
    conditioned model's own), as :meth:`MotionPredictor.predict` widens it.

    Shape:
        -> (L, D), (L, D), L the samples until the point estimate's phase passes 1.
    """
    from torchmotion.online.bands import band_factor, is_identity

    t, duration = snap["t"], float(model.duration)
    phases = B.future_phases(snap["onset_time"], t, snap["speed"], duration, rate)
    factor = None
    if bands is not None and not is_identity(bands[0]):
        progress = min(max(snap["speed"] * (t - snap["onset_time"]) / rate / duration, 0.0), 1.0)
        ahead = torch.arange(1, phases.shape[0] + 1, dtype=torch.float64) / rate
        factor = band_factor(*bands, torch.tensor(progress, dtype=torch.float64), ahead)[:, None]  # (L, 1)
    if snap.get("belief_points"):  # the phase belief's forecast: the mixture over its points, moment-matched
        return _mixture_mean_std(conditioned_model(model, snap), snap["belief_points"], t, phases.shape[0],
                                 duration, rate, factor)
    mean, std = B.predictive_mean_std(conditioned_model(model, snap), phases)
    return mean, std if factor is None else std * factor.to(std.dtype)


def _predict(state, kind, rec, model, snap, Y, end, rate, bands=None) -> None:
    t = snap["t"]
    truth = Y[t + 1 : end]
    t0 = time.perf_counter()
    mean, std = forecast_mean_std(model, snap, rate, bands)
    state.time(kind, "prediction_of_remainder", time.perf_counter() - t0)
    rec["framework"] = M.prediction_score(mean, truth, std)
    if bands is not None and bands[0]:  # the same forecast before calibration (same mean: only the bands differ)
        rec["framework_uncalibrated"] = M.prediction_score(*_swap(forecast_mean_std(model, snap, rate), truth))
    # the unconditioned model at the same phases (eq. 4 with the prior)
    phases = B.future_phases(snap["onset_time"], t, snap["speed"], float(model.duration), rate)
    rec["model_mean"] = M.prediction_score(*_swap(B.predictive_mean_std(model, phases), truth))
    # same elements as the framework: the shorter of its predicted remainder and the truth
    rec["hold_last"] = M.prediction_score(B.hold_last(Y[t], min(truth.shape[0], phases.shape[0])), truth)
    rec["nis"] = snap["nis"]


def _mixture_mean_std(model, points: dict, t: int, length: int, duration: float, rate: float, factor=None):
    """Mean and std per sample of the mixture over the belief's points (each at its own phases) for the ``length``
    samples after ``t`` (those of the point estimate's remainder); ``factor`` (length, 1) widens every component."""
    k = torch.arange(t + 1, t + 1 + length, dtype=torch.float64)
    mean = second = torch.zeros(length, model.n_joints, dtype=torch.float64)
    for origin, speed, weight in zip(points["origin"], points["speed"], points["weight"]):
        m, sd = B.predictive_mean_std(model, (speed * (k - origin) / rate / duration).clamp(0.0, 1.0))
        sd = sd if factor is None else sd * factor.to(sd.dtype)
        mean = mean + weight * m
        second = second + weight * (sd * sd + m * m)
    return mean, (second - mean * mean).clamp_min(0.0).sqrt()


def _swap(mean_std, truth):
    return mean_std[0], truth, mean_std[1]


def _oracle(db, names, label, Yseg, true_phase, level, rho2, every):
    model = db.models[names.index(label)]
    hit = torch.nonzero(true_phase >= level - 1e-9).reshape(-1)
    if not hit.numel() or int(hit[0]) + 1 >= Yseg.shape[0]:
        return M.PredictionScore(0, 0.0, 0.0, 0)
    c = int(hit[0])
    mean, std, _ = B.conditioned_prediction(model, true_phase[: c + 1], Yseg[: c + 1], level,
                                            true_phase[c + 1 :].clamp(0, 1), rho2, every)
    return M.prediction_score(mean, Yseg[c + 1 :], std)


def _maybe_example(state, kind, fold, stream, k, out, db, names, det, rate, bands=None) -> None:
    """Keep Fig. 4 candidates: every demonstration of the first label registered at every level.

    They are kept per model type under the same key ``(fold, trial, segment)``, so that the figure can show the
    same demonstration for PPCA and ProMP (the first one with the right model selected at every level under
    both, as the study's figure; failing that, the first one both registered) — see ``report._pick_example``.
    """
    if det is None:
        return
    start, end, label = stream.segments[k]
    if label != state.info["labels"][0]:
        return
    Y = stream.values.to(torch.float64)
    panels = []
    for level in [float(x) for x in state.cfg["evaluation"]["levels"]]:
        snap = out["snapshots"].get((det, level))
        if snap is None:
            return
        model = db.models[snap["selected"]]
        # the point estimate's forecast (the figure's band, widened by the fold's band parameter if calibrated)
        mean, std = forecast_mean_std(model, {**snap, "belief_points": None}, rate, bands)
        post = torch.softmax(snap["log_posterior"].double(), -1)
        panels.append({"level": level, "t": snap["t"], "selected": names[snap["selected"]], "mean": mean,
                       "std": std, "posterior": {n: float(p) for n, p in zip(names, post)},
                       "nis": snap["nis"] if snap["nis"] == snap["nis"] else None})
    example = {"fold": fold.name, "trial": stream.trial, "label": label, "start": start, "end": end,
               "onset": det, "values": Y, "rate": rate, "joints": state.info["joints"], "panels": panels,
               "correct": all(p["selected"] == label for p in panels)}
    state.examples.setdefault(kind, {})[(fold.name, stream.trial, k)] = example
