"""IV-A, IV-C and IV-D from the outputs of one predictor run over a fold's held-out streams.

Per labelled demonstration the detected onset is matched (:func:`metrics.match_onsets`). For each progress level
``p`` the instance is *registered* at the first sample, after the matched onset and before the labelled end
(plus ``end_slack``), at which the predictor is inside that same motion and the selected model's phase has
reached ``p``; the instance is an onset failure when the demonstration's onset was missed and an IEKF failure
when the phase never got there. At a registered instance:

* intent: the selected model against the label; the nearest-neighbour DTW baseline on the same prefix;
* prediction from the next sample on (the last conditioning is at ``p`` itself): the framework (selected model
  conditioned on the 5 % crossings of its estimated phase, eq. 4 at the phases its estimated speed gives), the
  unconditioned mean at those phases, and the last observation held;
* the oracle (true model, true phases, conditioned at the true 5 % crossings) is scored on *every* demonstration,
  registered or not, because it needs neither onset nor phase estimation.
"""

from __future__ import annotations

import time

import torch

from torchmotion.evaluation import baselines as B
from torchmotion.evaluation import metrics as M

__all__ = ["evaluate_streams", "registration_index"]


def registration_index(active, onset, phase_selected, start: int, stop: int, detected: int, level: float) -> int | None:
    """First sample in ``[start, stop)`` inside the motion that began at ``detected`` with phase >= ``level``.

    Shape:
        active (T,), onset (T,), phase_selected (T,) -> index or None.
    """
    stop = min(stop, active.shape[0])
    if start >= stop:
        return None
    a, o, p = active[start:stop], onset[start:stop], phase_selected[start:stop]
    ok = a.bool() & (o == detected) & (torch.nan_to_num(p, nan=-1.0) >= level - 1e-9)
    hit = torch.nonzero(ok).reshape(-1)
    return start + int(hit[0]) if hit.numel() else None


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
    every = float(getattr(ocfg, "conditioning_every", 0.05))
    demos, demo_labels = [], []
    for label, ds in fold.train.items():
        demos += list(ds)
        demo_labels += [label] * len(ds)
    onsets = state.onset.setdefault(kind, [])
    records = state.instances.setdefault(kind, [])
    for stream, out in zip(fold.streams, outputs):
        Y = stream.values.to(torch.float64)
        detections = M.detected_onsets(out["active"], out["onset"])
        segs = [(s, e) for s, e, _ in stream.segments]
        onsets.append(M.onset_counts(detections, segs, tol))
        matched = M.match_onsets(detections, segs, tol)
        sel_all = out["selected"].long().clamp_min(0)
        phase_sel = out["phase"].gather(-1, sel_all[:, None])[:, 0].to(torch.float64)
        for k, ((start, end, label), det) in enumerate(zip(stream.segments, matched)):
            true_phase = stream.true_phase(k)
            for level in levels:
                rec = {"fold": fold.name, "trial": stream.trial, "segment": k, "label": label, "level": level,
                       "onset_true": start, "onset_detected": det}
                rec["oracle"] = _oracle(db, names, label, Y[start:end], true_phase, level, rho2, every)
                t = None if det is None else registration_index(out["active"], out["onset"], phase_sel,
                                                               det, end + slack, det, level)
                if det is None:
                    rec["status"] = M.ONSET_FAILURE
                elif t is None:
                    rec["status"] = M.IEKF_FAILURE
                else:
                    rec["status"] = M.REGISTERED
                    sel = int(sel_all[t])
                    rec.update(t=t, selected=names[sel], correct=names[sel] == label,
                               posterior=torch.softmax(out["log_posterior"][t].double(), -1).tolist())
                    _predict(state, kind, rec, db.models[sel], Y, det, t, end, phase_sel, float(out["speed"][t, sel]),
                             level, rho2, every, rate)
                    if "nn_dtw" in ev["baselines"]:
                        t0 = time.perf_counter()
                        nn = B.nearest_neighbour_intent(Y[det : t + 1], demos, demo_labels,
                                                        int(ev.get("dtw_downsample", 1)))
                        state.time(kind, "nn_dtw_intent", time.perf_counter() - t0)
                        rec["nn_dtw"] = nn == label
                records.append(rec)
            _maybe_example(state, kind, fold, stream, k, out, db, names, matched[k], phase_sel, rho2, every, rate)


def _predict(state, kind, rec, model, Y, det, t, end, phase_sel, speed, level, rho2, every, rate) -> None:
    truth = Y[t + 1 : end]
    duration = float(model.duration)
    phases = B.future_phases(det, t, speed, duration, rate)
    t0 = time.perf_counter()
    mean, std, nis = B.conditioned_prediction(model, phase_sel[det : t + 1], Y[det : t + 1], level, phases, rho2, every)
    state.time(kind, "conditioning_and_prediction", time.perf_counter() - t0)
    rec["framework"] = M.prediction_score(mean, truth, std)
    # the unconditioned model at the same phases (eq. 4 with the prior)
    with torch.no_grad():
        m_mean, m_var = model.predict_mean_var(phases.to(model.prior_mean.dtype))
    rec["model_mean"] = M.prediction_score(m_mean, truth, m_var.clamp_min(0).sqrt())
    rec["hold_last"] = M.prediction_score(B.hold_last(Y[t], truth.shape[0]), truth)
    rec["nis"] = None if nis is None else [float(x) for x in torch.as_tensor(nis).reshape(-1)]


def _oracle(db, names, label, Yseg, true_phase, level, rho2, every):
    model = db.models[names.index(label)]
    hit = torch.nonzero(true_phase >= level - 1e-9).reshape(-1)
    if not hit.numel() or int(hit[0]) + 1 >= Yseg.shape[0]:
        return M.PredictionScore(0, 0.0, 0.0, 0)
    c = int(hit[0])
    mean, std, _ = B.conditioned_prediction(model, true_phase[: c + 1], Yseg[: c + 1], level,
                                            true_phase[c + 1 :].clamp(0, 1), rho2, every)
    return M.prediction_score(mean, Yseg[c + 1 :], std)


def _maybe_example(state, kind, fold, stream, k, out, db, names, det, phase_sel, rho2, every, rate) -> None:
    """Keep Fig. 4 data for the first demonstration of the first label that is registered at every level."""
    if kind in state.examples or det is None:
        return
    start, end, label = stream.segments[k]
    if label != state.info["labels"][0]:
        return
    Y = stream.values.to(torch.float64)
    panels = []
    for level in [float(x) for x in state.cfg["evaluation"]["levels"]]:
        sel_all = out["selected"].long().clamp_min(0)
        t = registration_index(out["active"], out["onset"], phase_sel, det, end + int(state.cfg["evaluation"]["end_slack"]),
                               det, level)
        if t is None:
            return
        sel = int(sel_all[t])
        model = db.models[sel]
        phases = B.future_phases(det, t, float(out["speed"][t, sel]), float(model.duration), rate)
        mean, std, nis = B.conditioned_prediction(model, phase_sel[det : t + 1], Y[det : t + 1], level, phases,
                                                  rho2, every)
        post = torch.softmax(out["log_posterior"][t].double(), -1)
        panels.append({"level": level, "t": t, "selected": names[sel], "mean": mean.detach(), "std": std.detach(),
                       "posterior": {n: float(p) for n, p in zip(names, post)},
                       "nis": None if nis is None else float(torch.as_tensor(nis).reshape(-1)[-1])})
    state.examples[kind] = {"fold": fold.name, "trial": stream.trial, "label": label, "start": start, "end": end,
                            "onset": det, "values": Y, "rate": rate, "joints": state.info["joints"], "panels": panels}
