"""Pool the per-instance records of a run into the numbers of the report (all JSON-serialisable)."""

from __future__ import annotations

import math

from torchmotion.evaluation import metrics as M

__all__ = ["STUDY", "summarise", "losses_to_baselines"]

#: The study's published figures (section IV), quoted beside ours for orientation.
STUDY = {
    "phase": {"runs": 188, "failures": 14, "success_rate": 92.55, "dist_iekf": 11.104, "dist_mhe": 10.137,
              "iekf_ms": 3.41, "mhe_ms": 4.99},
    "onset": {"evaluation_ms": 90.0},
    "intent": {"ppca": {"demos": 188, "instances": 564, "registered": 500, "correct": 435, "accuracy": 87, "overall": 77},
               "promp": {"demos": 188, "instances": 564, "registered": 513, "correct": 456, "accuracy": 89, "overall": 81}},
    "prediction": {"ppca": {0.2: 47.96, 0.5: 54.05, 0.8: 11.74}, "promp": {0.2: 38.21, 0.5: 42.96, 0.8: 14.65}},
    "conditioning_ms": {"ppca": 0.06, "promp": 0.07},
    "lifting": {"accuracy": 100.0, "ppca": {0.2: 29.71, 0.5: 18.69, 0.8: 8.62}, "promp": {0.2: 23.53, 0.5: 22.59, 0.8: 21.10}},
}


def _score(s: M.PredictionScore) -> dict:
    return {"n": s.n, "mae_deg": s.mae, "nlpd": s.nlpd, "coverage95_pct": s.coverage,
            "coverage_pct": {str(q): c for q, c in s.coverage_at().items()}}


def _pool(records, key) -> M.PredictionScore:
    return M.aggregate_predictions([r[key] for r in records if key in r])


def _ms(timing: dict, name: str) -> float:
    total, count = timing.get(name, (math.nan, 0))
    return 1e3 * total / count if count else math.nan


def summarise(state) -> dict:
    """Every number of the report, per model type (``ppca``, ``promp``) and progress level."""
    ev = state.cfg["evaluation"]
    levels = [float(x) for x in ev["levels"]]
    out: dict = {"data": state.info, "seconds": state.seconds, "cpu_seconds": getattr(state, "cpu_seconds", float("nan")), "models": {}}
    for kind in state.cfg["models"]:
        timing = state.timing.get(kind, {})
        k: dict = {}
        onset = state.onset.get(kind, [])
        if onset:
            total = onset[0]
            for c in onset[1:]:
                total = total + c
            k["onset"] = total.as_dict()
        k["timing_ms"] = {name: _ms(timing, name) for name in timing}
        runs = state.phase_runs.get(kind, [])
        if runs:
            pr = M.iekf_success([r["final_phase"] for r in runs], float(ev["failure_phase"]))
            k["phase"] = {"runs": pr.runs, "failures": pr.failures, "success_rate": pr.success_rate}
            if any("predictor_final_phase" in r for r in runs):
                pp = M.iekf_success([r.get("predictor_final_phase", float("nan")) for r in runs], float(ev["failure_phase"]))
                k["phase"].update(predictor_failures=pp.failures, predictor_success_rate=pp.success_rate)
            if any("dist_iekf" in r for r in runs):
                d = [r for r in runs if "dist_iekf" in r]
                k["phase"]["dist_iekf"] = sum(r["dist_iekf"] for r in d) / len(d)
                k["phase"]["dist_mhe"] = sum(r["dist_mhe"] for r in d) / len(d)
        recs = state.instances.get(kind, [])
        if recs:
            intent, pred, nn = {}, {}, {}
            for level in levels + ["all"]:
                rs = [r for r in recs if level == "all" or r["level"] == level]
                table = M.intent_table([r["status"] for r in rs], [r.get("correct", False) for r in rs])
                intent[str(level)] = table.as_dict()
                reg = [r for r in rs if r["status"] == M.REGISTERED]
                with_nn = [r for r in reg if "nn_dtw" in r]
                nn[str(level)] = {"registered": len(with_nn), "correct": sum(r["nn_dtw"] for r in with_nn),
                                  "accuracy": 100.0 * sum(r["nn_dtw"] for r in with_nn) / len(with_nn) if with_nn else math.nan,
                                  "framework_accuracy_same": 100.0 * sum(r["correct"] for r in with_nn) / len(with_nn)
                                  if with_nn else math.nan}
                pred[str(level)] = {m: _score(_pool(reg, m)) for m in ("framework", "model_mean", "hold_last")}
                if any("framework_uncalibrated" in r for r in reg):  # the same forecasts before the bands' fit
                    pred[str(level)]["framework_uncalibrated"] = _score(_pool(reg, "framework_uncalibrated"))
                pred[str(level)]["oracle"] = _score(_pool(rs, "oracle"))
            k["intent"], k["prediction"], k["nn_dtw_intent"] = intent, pred, nn
            # when the motion started by the predictor (the belief's origin; the detected onset with the IEKF)
            # against the labelled onset, in samples, on the registered instances
            k["origin_error"] = {}
            for level in levels:
                e = [r["motion_start"] - r["onset_true"] for r in recs
                     if r["level"] == level and r["status"] == M.REGISTERED and r.get("motion_start") is not None]
                k["origin_error"][str(level)] = {"n": len(e), "mean": sum(e) / len(e) if e else math.nan,
                                                 "mean_abs": sum(abs(x) for x in e) / len(e) if e else math.nan}
            k["demonstrations"] = len({(r["fold"], r["trial"], r["segment"]) for r in recs})
        if getattr(state, "calibration", None) and state.calibration.get(kind):
            k["calibration"] = state.calibration[kind]
        lift = state.lifting.get(kind, [])
        if lift:
            k["lifting"] = {}
            for level in levels + ["all"]:
                rs = [r for r in lift if level == "all" or r["level"] == level]
                k["lifting"][str(level)] = {
                    "instances": len(rs), "accuracy": 100.0 * sum(r["correct"] for r in rs) / len(rs),
                    **{m: _score(_pool(rs, m)) for m in ("framework", "model_mean", "hold_last")}}
        out["models"][kind] = k
    out["losses_to_baselines"] = losses_to_baselines(out, levels)
    # the other phase estimates on the same streams: intent, prediction and onsets per model type and level
    out["phase_compare"] = {}
    for phase, alt in (getattr(state, "compare", None) or {}).items():
        s_alt = summarise(alt)
        out["phase_compare"][phase] = {
            kind: {key: k[key] for key in ("onset", "intent", "prediction", "origin_error", "timing_ms") if key in k}
            for kind, k in s_alt["models"].items()}
    return out


def losses_to_baselines(summary: dict, levels) -> list[dict]:
    """Every (model type, level, metric) where a baseline beats the framework, biggest gap first."""
    losses = []
    for kind, k in summary["models"].items():
        for level in [str(x) for x in levels]:
            p = k.get("prediction", {}).get(level)
            if p:
                fw = p["framework"]["mae_deg"]
                for base in ("hold_last", "model_mean", "oracle"):
                    b = p[base]["mae_deg"]
                    if math.isfinite(fw) and math.isfinite(b) and b < fw and base != "oracle":
                        losses.append({"model": kind, "level": level, "metric": "prediction MAE (deg)",
                                       "framework": fw, "baseline": base, "baseline_value": b, "gap": fw - b})
            n = k.get("nn_dtw_intent", {}).get(level)
            if n and n["registered"] and n["accuracy"] > n["framework_accuracy_same"]:
                losses.append({"model": kind, "level": level, "metric": "intent accuracy (%)",
                               "framework": n["framework_accuracy_same"], "baseline": "nn_dtw",
                               "baseline_value": n["accuracy"], "gap": n["accuracy"] - n["framework_accuracy_same"]})
            lf = k.get("lifting", {}).get(level)
            if lf:
                fw = lf["framework"]["mae_deg"]
                for base in ("hold_last", "model_mean"):
                    b = lf[base]["mae_deg"]
                    if math.isfinite(fw) and math.isfinite(b) and b < fw:
                        losses.append({"model": kind, "level": level, "metric": "lifting prediction MAE (deg)",
                                       "framework": fw, "baseline": base, "baseline_value": b, "gap": fw - b})
    return sorted(losses, key=lambda d: -d["gap"])
