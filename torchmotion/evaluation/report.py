"""Write a run's ``report.md``, ``results.json`` and PNG figures (study Fig. 3 and Fig. 4), atomically.

matplotlib is imported inside the figure functions (Agg backend), never at import time of this package.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import torch

from torchmotion._atomic import atomic_open
from torchmotion.evaluation.summary import STUDY, summarise

__all__ = ["write_report", "atomic_write_text", "render_markdown"]


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (creating its folder)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "w") as handle:
        handle.write(text)


def _savefig(fig, path: Path) -> None:
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, dpi=110, bbox_inches="tight", format="png")


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items() if not str(k).startswith("_") or k in ("_path", "_mode")}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if torch.is_tensor(x):
        return _jsonable(x.tolist())
    return x


def write_report(state, out_dir: str | os.PathLike, figures: bool | None = None) -> dict:
    """Summarise ``state`` and write the report files into ``out_dir``; returns the summary dict."""
    from torchmotion.evaluation.experiments import versions

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(state)
    summary["config"] = state.cfg
    summary["versions"] = versions()
    summary["study"] = STUDY if quotes_study(state.cfg, summary["data"]) else None  # not for other motions
    figs = []
    if state.cfg["evaluation"].get("figures", True) if figures is None else figures:
        figs = write_figures(state, out)
    summary["figures"] = figs
    summary["figure_captions"] = state.figure_captions if figs else {}
    summary["records"] = _records(state)
    atomic_write_text(out / "results.json", json.dumps(_jsonable(summary), indent=1, sort_keys=False) + "\n")
    atomic_write_text(out / "report.md", render_markdown(summary))
    return summary


def _records(state) -> dict:
    """Per-instance and per-run records (compact), so every pooled number can be audited or re-pooled."""
    keys = ("fold", "trial", "segment", "label", "level", "status", "onset_true", "onset_detected", "t", "selected",
            "correct", "nn_dtw")
    out = {}
    for kind in state.cfg["models"]:
        rows = []
        for r in state.instances.get(kind, []):
            row = {k: r[k] for k in keys if k in r}
            for m in ("framework", "framework_uncalibrated", "model_mean", "hold_last", "oracle"):
                if m in r:
                    row[m] = {"n": r[m].n, "mae": r[m].mae, "coverage": r[m].coverage}
            rows.append(row)
        runs = [{k: r[k] for k in ("fold", "trial", "label", "start", "final_phase", "predictor_final_phase",
                                   "failed", "dist_iekf", "dist_mhe") if k in r}
                for r in state.phase_runs.get(kind, [])]
        lifts = [{k: r[k] for k in ("fold", "demo", "level", "selected", "correct")} | {"mae": r["framework"].mae}
                 for r in state.lifting.get(kind, [])]
        out[kind] = {"instances": rows, "phase_runs": runs, "lifting": lifts}
    return out


# ---------------------------------------------------------------------------------------------------- markdown
def _f(x, digits=2, pct=False) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    if isinstance(x, int):
        return str(x)
    return f"{x:.{digits}f}"


def _table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _count(n: int, noun: str) -> str:
    """``1 fold``, ``2 folds``."""
    return f"{n} {noun}" + ("" if n == 1 else "s")


def quotes_study(cfg: dict, data: dict) -> bool:
    """The study's figures are quoted beside a run only when it recognises the study's motions (squat, stoop).

    Its numbers for squats and stoops say nothing about another pair of motions (OpenCap's squat against
    sit-to-stand, CMU's exercise routines), which are compared with their own baselines instead.
    """
    return sorted(data.get("labels", [])) == ["squat", "stoop"]


def render_markdown(s: dict) -> str:
    cfg, data = s["config"], s["data"]
    all_kinds = list(s["models"])
    K = {k: s["models"][k] for k in all_kinds}
    title = {"ppca": "PPCA", "promp": "ProMP"}
    levels = [str(float(x)) for x in cfg["evaluation"]["levels"]]
    lv = lambda l: f"{round(float(l) * 100)} %"  # noqa: E731
    md = [f"# torchmotion evaluation: `{cfg['name']}`\n"]
    n_folds, possible = len(data["folds"]), data.get("possible_folds", len(data["folds"]))
    folds = f"{n_folds} of the {possible} folds of the full protocol" if possible > n_folds else _count(n_folds, "fold")
    md.append(
        f"Dataset `{data['dataset']}`, motions {', '.join(data['labels'])}, joints {', '.join(data['joints'])} at "
        f"{data['rate']:g} Hz; {folds} ({cfg['cv']} held out: "
        f"{', '.join(map(str, data['folds']))}), {_count(data['streams'], 'held-out stream')} with "
        f"{_count(data['test_demonstrations'], 'labelled demonstration')}. "
        f"Config `{os.path.relpath(cfg['_path']) if cfg.get('_path') else 'defaults'}`"
        f"{' (' + cfg['_mode'] + ')' if cfg.get('_mode') else ''}; run time {s['seconds']:.0f} s wall, {s.get('cpu_seconds', 0):.0f} s CPU; "
        f"torch {s['versions']['torch']}, torchmotion {s['versions']['torchmotion']}, python {s['versions']['python']}.\n"
    )
    if data.get("dropped_labels"):
        md.append("Motions left out because the segmentation found too few repetitions to learn from in some fold "
                  f"(fewest training repetitions): {data['dropped_labels']}.\n")
    quote = quotes_study(cfg, data)
    if quote:
        md.append("The study's figures (8 real subjects, Vicon + OpenSim) are quoted for orientation only: the data "
                  "differ.\n")
    else:
        md.append(f"The study's figures are not quoted here: they are for squats and stoops of its 8 subjects, not "
                  f"for {' and '.join(data['labels'])}. Compare the framework with the baselines scored on the same "
                  "instances of this run (nearest-neighbour DTW, unconditioned mean, hold last observation, "
                  "oracle).\n")

    kinds = [k for k in all_kinds if "onset" in K[k]]
    if kinds:
        md.append("## IV-A Onset detection (study Table I)\n")
        rows = []
        for name, key, d in (("P+ correct (%)", "p_plus", 1), ("P− false positives (%)", "p_minus", 1),
                             ("N− missed (%)", "n_minus", 1), ("E_abs,avg (samples)", "mean_abs_error", 1),
                             ("labelled onsets", "n_segments", 0)):
            rows.append([name] + [_f(K[k].get("onset", {}).get(key), d) for k in kinds])
        rows.append(["predictor step per sample and stream (ms)"] + [_f(K[k]["timing_ms"].get("predictor_step"), 3) for k in kinds])
        md.append(_table([""] + [title[k] for k in kinds], rows))
        md.append(f"A detection counts as P+ inside the labelled segment or up to {cfg['evaluation']['onset_tolerance']} "
                  "samples before its labelled onset (the nearest one per segment); others are P−. The study does not "
                  "quote its table I values in the text; it needed 90 ms per onset evaluation.\n")

    kinds = [k for k in all_kinds if "phase" in K[k]]
    if kinds:
        md.append("## IV-B Phase speed (IEKF from the labelled onset)\n")
        st = STUDY["phase"]
        rows = [["runs"] + [_f(K[k].get("phase", {}).get("runs")) for k in kinds] + [st["runs"]],
                ["failures (final phase < 0.7)"] + [_f(K[k].get("phase", {}).get("failures")) for k in kinds] + [st["failures"]],
                ["IEKF success (%)"] + [_f(K[k].get("phase", {}).get("success_rate")) for k in kinds] + [st["success_rate"]],
                ["failures inside the predictor (conditioned mean)"] + [_f(K[k].get("phase", {}).get("predictor_failures")) for k in kinds] + ["–"],
                ["success inside the predictor (%)"] + [_f(K[k].get("phase", {}).get("predictor_success_rate")) for k in kinds] + ["–"],
                ["avg cumulative distance IEKF → full MHE"] + [_f(K[k].get("phase", {}).get("dist_iekf"), 3) for k in kinds] + [st["dist_iekf"]],
                ["avg cumulative distance MHE(10) → full MHE"] + [_f(K[k].get("phase", {}).get("dist_mhe"), 3) for k in kinds] + [st["dist_mhe"]],
                ["time per IEKF estimate (ms)"] + [_f(K[k]["timing_ms"].get("iekf_update"), 3) for k in kinds] + [st["iekf_ms"]],
                ["time per MHE(10) estimate (ms)"] + [_f(K[k]["timing_ms"].get("mhe10_estimate"), 3) for k in kinds] + [st["mhe_ms"]]]
        if not quote:
            rows = [r[:-1] for r in rows]
        md.append(_table([""] + [title[k] for k in kinds] + (["study (PPCA)"] if quote else []), rows))
        md.append("The IEKF alone tracks the true model's prior mean (the phase module on its own, as in the study); "
                  "inside the predictor the selected model's filter tracks its conditioned mean, started at the "
                  "labelled onset. IEKF time is per sample for all demonstrations of one label in a batch.\n")

    kinds = [k for k in all_kinds if "intent" in K[k]]
    if kinds:
        md.append("## IV-C Intent estimation (study Table II)\n")
        rows = []
        for name, key in (("Total # demos", None), ("Total # instances", "instances"), ("→ onset detection failure", "onset_failures"),
                          ("→ IEKF failure", "iekf_failures"), ("Registered instances", "registered"),
                          ("Correct estimated", "correct"), ("Intent estimation accuracy (%)", "accuracy"),
                          ("Overall performance (%)", "overall")):
            ours = [_f(K[k].get("demonstrations") if key is None else K[k]["intent"]["all"][key], 1) for k in kinds]
            stud = [STUDY["intent"][k].get({None: "demos"}.get(key, key), "–") for k in kinds]
            rows.append([name] + ours + (stud if quote else []))
        md.append(_table([""] + [title[k] for k in kinds] + ([f"study {title[k]}" for k in kinds] if quote else []),
                         rows))
        rows = []
        for l in levels:
            rows.append([lv(l)] + sum(([_f(K[k]["intent"][l]["accuracy"], 1), _f(K[k]["intent"][l]["overall"], 1),
                                        _f(K[k]["nn_dtw_intent"][l]["accuracy"], 1)] for k in kinds), []))
        md.append("Per level; the nearest-neighbour DTW baseline (open-end DTW of the same observed prefix against every "
                  "training demonstration) is scored on the same registered instances:\n\n")
        md.append(_table(["level"] + sum(([f"{title[k]} accuracy", f"{title[k]} overall", f"{title[k]} NN-DTW accuracy"]
                                          for k in kinds), []), rows))

    kinds = [k for k in all_kinds if "prediction" in K[k]]
    if kinds:
        md.append("## IV-D Prediction of the rest of the motion (mean absolute error, degrees)\n")
        rows = []
        for l in levels:
            for k in kinds:
                p = K[k]["prediction"][l]
                rows.append([lv(l), title[k], _f(p["framework"]["mae_deg"])]
                            + ([_f(STUDY["prediction"][k].get(float(l)))] if quote else [])
                            + [_f(p["model_mean"]["mae_deg"]), _f(p["hold_last"]["mae_deg"]), _f(p["oracle"]["mae_deg"]),
                               _f(p["framework"]["nlpd"]), _f(p["framework"]["coverage95_pct"], 1),
                               _f(p["oracle"]["coverage95_pct"], 1), p["framework"]["n"]])
        md.append(_table(["level", "model", "framework"] + (["study"] if quote else [])
                         + ["unconditioned mean", "hold last obs.", "oracle (true phase+model)", "framework NLPD",
                            "framework 95 % coverage", "oracle 95 % coverage", "elements"], rows))
        md.append("Framework, unconditioned mean and hold-last are scored on the same registered instances, from the sample "
                  "after the last conditioning to the end of the shorter of prediction and truth; the oracle on every "
                  "demonstration (it needs no onset or phase estimate; its 'true phase' is the data set's own where known "
                  "(synthetic data), else linear in time over the labelled segment, so on real data it is an "
                  "approximation of an oracle). NLPD: mean negative log predictive density per "
                  "element (nats); coverage: share of true samples inside the predicted 95 % band (the study did not "
                  "report calibration).\n")
        rows = [[title[k], _f(K[k]["timing_ms"].get("prediction_of_remainder"), 3),
                 _f(K[k]["timing_ms"].get("oracle_conditioning_and_prediction"), 3)]
                + ([STUDY["conditioning_ms"][k]] if quote else []) for k in kinds]
        md.append(_table(["model", "predicting the remainder (ms)", "oracle: up to 16 conditionings + prediction (ms)"]
                         + (["study: one conditioning (ms)"] if quote else []), rows))

        md.append(_bands_section(cfg, K, kinds, levels, title, lv))

    compare = s.get("phase_compare") or {}
    kinds = [k for k in all_kinds if "prediction" in K[k]]
    if kinds:
        own = (cfg.get("online") or {}).get("phase", "belief")
        md.append(f"## Phase estimate: `{own}` (this config's){''.join(f' against `{p}`' for p in compare)}, "
                  "same streams\n")
        rows = []
        for l in levels:
            for k in kinds:
                for phase, src in [(own, K[k])] + [(p, compare[p].get(k, {})) for p in compare]:
                    if "prediction" not in src:
                        continue
                    p_, i_ = src["prediction"][l], src["intent"][l]
                    o_ = src.get("origin_error", {}).get(l, {})
                    on = src.get("onset", {})
                    rows.append([lv(l), title[k], phase, _f(i_["accuracy"], 1), _f(i_["overall"], 1),
                                 _f(K[k]["nn_dtw_intent"][l]["accuracy"], 1) if phase == own else "–",
                                 _f(p_["framework"]["mae_deg"]), _f(p_["framework"]["coverage95_pct"], 1),
                                 _f(p_["model_mean"]["mae_deg"]), _f(p_["hold_last"]["mae_deg"]),
                                 _f(p_["oracle"]["mae_deg"]), _f(o_.get("mean"), 1), _f(o_.get("mean_abs"), 1),
                                 _f(on.get("p_plus"), 1), _f(on.get("p_minus"), 1)])
        md.append(_table(["level", "model", "phase", "intent accuracy (%)", "overall (%)", "NN-DTW (%)",
                          "MAE", "95 % coverage", "unconditioned mean", "hold last", "oracle",
                          "origin error mean", "origin error mean abs", "onset P+ (%)", "onset P− (%)"], rows))
        md.append("Each phase estimate runs on the same held-out streams (the onset rule is the same; a motion's end, "
                  "and so the next onset, may differ) and is scored on its own registered instances; NN-DTW on the "
                  "config's own. Origin error: when the predictor says the motion started (the belief's origin; the "
                  "detected onset with the IEKF) less the labelled onset, samples.\n")

    kinds = [k for k in all_kinds if "lifting" in K[k]]
    if kinds:
        md.append("## IV-E Lifting (onset and phase estimation off, database: squat, stoop, lift)\n")
        rows = []
        for l in levels:
            for k in kinds:
                p = K[k]["lifting"][l]
                study = [STUDY["lifting"]["accuracy"], _f(STUDY["lifting"][k].get(float(l)))] if quote else ["", ""]
                rows.append([lv(l), title[k], _f(p["accuracy"], 1), study[0], _f(p["framework"]["mae_deg"]), study[1],
                             _f(p["model_mean"]["mae_deg"]), _f(p["hold_last"]["mae_deg"]),
                             _f(p["framework"]["coverage95_pct"], 1)])
            if not quote:
                rows = [[c for j, c in enumerate(r) if j not in (3, 5)] for r in rows]
        header = ["level", "model", "accuracy (%)", "study", "MAE framework", "study", "unconditioned mean",
                  "hold last obs.", "95 % coverage"]
        md.append(_table(header if quote else [c for j, c in enumerate(header) if j not in (3, 5)], rows))

    md.append("## Where the framework loses to a baseline\n")
    losses = s["losses_to_baselines"]
    for k in all_kinds:
        t = K[k].get("intent", {}).get("all")
        if t and t["registered"] < t["instances"]:
            md.append(f"- {title[k]}: the framework registered only {t['registered']} of {t['instances']} instances "
                      f"({t['onset_failures']} onset and {t['iekf_failures']} phase failures); the oracle, which needs "
                      "neither, predicts on all of them.")
    if not losses:
        md.append("\nOn the instances it registered, no baseline beats the framework in this run.\n")
    else:
        for d in losses:
            md.append(f"- {title[d['model']]}, {lv(d['level'])}, {d['metric']}: framework {_f(d['framework'])} vs "
                      f"{d['baseline']} {_f(d['baseline_value'])} (gap {_f(d['gap'])})")
    if s.get("figures"):
        md.append("\n## Figures\n")
        captions = s.get("figure_captions") or {}
        for f in s["figures"]:
            md.append(f"![{f}]({f})\n")
            if captions.get(f):
                md.append(f"*{f}*: {captions[f]}\n")
    return "\n".join(md) + "\n"


def _bands_section(cfg, K, kinds, levels, title, lv) -> str:
    """Coverage of the framework's bands at every nominal level per progress level, before and after the
    ``calibrate:`` fit, and the fitted band parameters."""
    from torchmotion.evaluation.metrics import NOMINAL

    calibrated = any("framework_uncalibrated" in K[k]["prediction"][l] for k in kinds for l in levels)
    md = ["### Calibration of the bands (coverage at nominal levels)\n"]
    head = [f"{round(q * 100)} %" for q in NOMINAL]
    rows = []
    for l in levels:
        for k in kinds:
            p = K[k]["prediction"][l]
            after = p["framework"].get("coverage_pct", {})
            before = p.get("framework_uncalibrated", p["framework"]).get("coverage_pct", {})
            cells = []
            for q in NOMINAL:
                b, a = before.get(str(q)), after.get(str(q))
                cells.append(f"{_f(b, 1)} → {_f(a, 1)}" if calibrated else _f(a, 1))
            nl = [_f(p.get("framework_uncalibrated", p["framework"])["nlpd"]), _f(p["framework"]["nlpd"])]
            rows.append([lv(l), title[k]] + cells + ([f"{nl[0]} → {nl[1]}"] if calibrated else [nl[1]]))
    md.append(_table(["level", "model"] + [f"{h} band" for h in head] + ["NLPD"], rows))
    c = cfg.get("calibrate") or {}
    if calibrated:
        md.append("Share of the true future inside the framework's central band of each nominal level (the band of "
                  "the moment-matched Gaussian, `|truth − mean| ≤ z_q std`), before → after the bands were "
                  "calibrated; the mean, and so MAE and intent, is the same. Per fold the band parameter (std × "
                  "a(p) (1 + b(p) τ), p the progress at the forecast, τ seconds ahead) was fitted on one inner "
                  "held-out subject, learned without the fold's held-out subject and played through the predictor, "
                  f"matching the coverage at {', '.join(f'{round(float(q) * 100)} %' for q in c.get('nominal', []))} "
                  f"(weights {c.get('weights')}); the reported subject is never used by the fit.\n")
        rows = []
        for k in kinds:
            for fold, r in (K[k].get("calibration") or {}).items():
                if "scale" not in r:
                    rows.append([title[k], fold, r["inner"], r["elements"], "– (no instance: uncalibrated)", "–"])
                    continue
                rows.append([title[k], fold, r["inner"], r["elements"],
                             " / ".join(f"{x:.2f}" for x in r["scale"]), " / ".join(f"{x:.1f}" for x in r["growth"])])
        if rows:
            knots = next((r["knots"] for k in kinds for r in (K[k].get("calibration") or {}).values()
                          if "knots" in r), [])
            at = " / ".join(f"{round(x * 100)} %" for x in knots)
            md.append(_table(["model", "fold", "calibrated on", "elements", f"scale a at {at}",
                              f"growth b (per s) at {at}"], rows))
    else:
        md.append("Share of the true future inside the framework's central band of each nominal level (the band of "
                  "the moment-matched Gaussian); the bands are the conditioned models' own (no `calibrate:` fit in "
                  "this config).\n")
    return "\n".join(md)


# ---------------------------------------------------------------------------------------------------- figures
TITLE = {"ppca": "PPCA", "promp": "ProMP"}


def write_figures(state, out: Path) -> list[str]:
    """Fig. 3 per model type and Fig. 4; returns the file names (captions in ``state.figure_captions``)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    captions = {}
    for kind, runs in state.phase_runs.items():
        if runs:
            name = f"fig3_phase_{kind}.png"
            captions[name] = _fig3(state, kind, runs, out / name, plt)
    summary = summarise(state)
    if any("prediction" in k for k in summary["models"].values()):
        captions["fig_reliability.png"] = _reliability(state, summary, out / "fig_reliability.png", plt)
    examples = _pick_example(state)
    if examples:
        captions["fig4_prediction.png"] = _fig4(state, examples, out / "fig4_prediction.png", plt)
    state.figure_captions = captions
    return list(captions)


def _fig3(state, kind: str, runs: list, path: Path, plt) -> str:
    from matplotlib.lines import Line2D

    threshold = state.cfg["evaluation"]["failure_phase"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    for r in runs:
        t = torch.arange(r["speed"].numel()) / state.info["rate"]
        color, alpha, z = ("tab:blue", 0.9, 3) if r["failed"] else ("0.6", 0.35, 1)
        axes[0].plot(t, r["speed"], color=color, alpha=alpha, lw=0.8, zorder=z)
        axes[1].plot(t, r["phase"], color=color, alpha=alpha, lw=0.8, zorder=z)
    n_fail = sum(r["failed"] for r in runs)
    axes[0].set(xlabel="time since the labelled onset (s)", ylabel="phase speed v (1 = the model's mean pace)",
                title=f"{TITLE.get(kind, kind)}: estimated phase speed")
    axes[1].set(xlabel="time since the labelled onset (s)", ylabel="phase s (0 = onset, 1 = end)",
                title=f"{TITLE.get(kind, kind)}: estimated phase, {n_fail} of {len(runs)} runs failed")
    axes[1].axhline(threshold, color="tab:red", ls="--", lw=0.8)
    handles = [Line2D([], [], color="0.6", lw=1.2, label=f"run that reached phase {threshold:g}"),
               Line2D([], [], color="tab:blue", lw=1.2, label=f"failure: final phase below {threshold:g}"),
               Line2D([], [], color="tab:red", ls="--", lw=0.8, label="failure threshold")]
    axes[1].legend(handles=handles, fontsize=7, loc="upper left")
    _savefig(fig, path)
    plt.close(fig)
    return (f"{TITLE.get(kind, kind)}, IV-B: the IEKF's phase speed (left) and phase (right) for every labelled "
            f"demonstration, each run alone from its labelled onset against its true model ({len(runs)} runs); "
            f"blue: the {n_fail} runs whose final phase stayed below {threshold:g} (counted as failures).")


def _reliability(state, summary: dict, path: Path, plt) -> str:
    """Coverage against nominal level per progress level, one panel per model type; dashed: before the
    calibration of the bands (when the config calibrates them)."""
    from torchmotion.evaluation.metrics import NOMINAL

    kinds = [k for k in state.cfg["models"] if "prediction" in summary["models"].get(k, {})]
    levels = [str(float(x)) for x in state.cfg["evaluation"]["levels"]]
    fig, axes = plt.subplots(1, len(kinds), figsize=(4.2 * len(kinds), 4), squeeze=False, constrained_layout=True)
    x = [100 * q for q in NOMINAL]
    calibrated = False
    for ax, kind in zip(axes[0], kinds):
        ax.plot([0, 100], [0, 100], color="0.6", lw=0.8, ls=":")
        for i, l in enumerate(levels):
            p = summary["models"][kind]["prediction"][l]
            color = f"C{i}"
            after = [p["framework"]["coverage_pct"].get(str(q)) for q in NOMINAL]
            label = f"{round(float(l) * 100)} % progress"
            if "framework_uncalibrated" in p:
                calibrated = True
                before = [p["framework_uncalibrated"]["coverage_pct"].get(str(q)) for q in NOMINAL]
                ax.plot(x, [float("nan") if v is None else v for v in before], color=color, ls="--", lw=1,
                        marker="o", ms=3, alpha=0.7)
                label += " (dashed: uncalibrated)" if i == 0 else ""
            ax.plot(x, [float("nan") if v is None else v for v in after], color=color, lw=1.5, marker="o", ms=4,
                    label=label)
        ax.set(xlim=(40, 100), ylim=(0, 100), xlabel="nominal level of the central band (%)",
               ylabel="share of the true future inside it (%)", title=f"{TITLE.get(kind, kind)}: reliability")
        ax.legend(fontsize=7, loc="upper left")
    _savefig(fig, path)
    plt.close(fig)
    return ("Reliability of the framework's bands of the rest of the motion: the share of the true future inside the "
            f"central band of nominal level {', '.join(f'{round(q * 100)} %' for q in NOMINAL)}, per progress level at "
            "which the forecast was made (dotted: perfect calibration)"
            + ("; solid: with the bands calibrated on an inner held-out subject per fold, dashed: before." if calibrated
               else "."))


def _pick_example(state) -> dict:
    """One demonstration for every model type of Fig. 4: the same one for all where possible.

    Preference: registered at every level by every model type with the right model selected each time (as the
    study's figure); then registered by all, with the most right selections; then each type's own first.
    """
    kinds = [k for k in state.cfg["models"] if state.examples.get(k)]
    if not kinds:
        return {}
    common = [key for key in state.examples[kinds[0]] if all(key in state.examples[k] for k in kinds)]
    if common:
        right = lambda key: sum(p["selected"] == state.examples[k][key]["label"]  # noqa: E731
                                for k in kinds for p in state.examples[k][key]["panels"])
        best = max(common, key=right)  # max keeps the first of equals: the run's order
        return {k: state.examples[k][best] for k in kinds}
    picked = {}
    for k in kinds:
        candidates = list(state.examples[k].values())
        picked[k] = next((c for c in candidates if c["correct"]), candidates[0])
    return picked


def _fig4(state, examples: dict, path: Path, plt) -> str:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    kinds = list(examples)
    levels = [float(x) for x in state.cfg["evaluation"]["levels"]]
    joints = state.info["joints"]
    D = min(3, len(joints))  # the first three joints (the CMU routines have eleven)
    fig = plt.figure(figsize=(4 * len(levels), 2.5 * D * len(kinds) + 1.1), layout="constrained")
    blocks = fig.subfigures(len(kinds), 1, squeeze=False)[:, 0]
    same = len({(e["fold"], e["trial"], e["start"]) for e in examples.values()}) == 1
    for block, kind in zip(blocks, kinds):
        ex = examples[kind]
        rate, onset, end = ex["rate"], ex["onset"], ex["end"]
        lo, hi = max(0, min(onset, ex["start"]) - 20), min(ex["values"].shape[0], end + 40)
        t = torch.arange(lo, hi) / rate
        axes = block.subplots(D, len(levels), squeeze=False, sharex=True)
        block.suptitle(f"{TITLE.get(kind, kind)}: {ex['label']} demonstration of {ex['trial']} (fold {ex['fold']} "
                       f"held out)", fontsize=10, fontweight="bold")
        for li, panel in enumerate(ex["panels"]):
            tp = panel["t"]
            ft = torch.arange(tp + 1, tp + 1 + panel["mean"].shape[0]) / rate
            for d in range(D):
                ax = axes[d, li]
                ax.plot(t, ex["values"][lo:hi, d], color="k", lw=1)
                ax.plot(ft, panel["mean"][:, d], color="tab:orange", lw=1.2)
                ax.fill_between(ft.numpy(), (panel["mean"][:, d] - 1.96 * panel["std"][:, d]).numpy(),
                                (panel["mean"][:, d] + 1.96 * panel["std"][:, d]).numpy(), color="tab:orange",
                                alpha=0.25, lw=0)
                ax.axvline(tp / rate, color="tab:blue", lw=1)
                ax.axvline(onset / rate, color="0.4", lw=0.9, ls=":")
                ax.axvline(ex["start"] / rate, color="tab:green", lw=0.9, ls="--")
                ax.tick_params(labelsize=7)
                if li == 0:
                    ax.set_ylabel(f"{joints[d]} (deg)", fontsize=8)
                if d == D - 1:
                    ax.set_xlabel("time in the recording (s)", fontsize=8)
                if d == 0:
                    p = panel["posterior"].get(ex["label"], float("nan"))
                    nis = "–" if panel["nis"] is None else f"{panel['nis']:.2f}"
                    mark = "" if panel["selected"] == ex["label"] else " (wrong)"
                    notes = []
                    if li and panel["t"] == ex["panels"][li - 1]["t"]:
                        notes.append("reached at the same sample as the level before (the phase jumped)")
                    left = panel["mean"].shape[0]
                    if left < 5:  # too short to see: say why
                        notes.append(f"{left} sample{'' if left == 1 else 's'} left to predict: the estimated "
                                     "phase was at its end")
                    ax.set_title(f"at {round(panel['level'] * 100)} %: selected {panel['selected']}{mark}\n"
                                 f"p({ex['label']}) = {p:.2f}, NIS = {nis} ({len(joints)} df)"
                                 + "".join(f"\n{n}" for n in notes), fontsize=8)
    handles = [Line2D([], [], color="k", lw=1, label="recorded joint angle"),
               Line2D([], [], color="tab:orange", lw=1.2, label="prediction of the selected model"),
               Patch(color="tab:orange", alpha=0.25, label="95 % band of the prediction"),
               Line2D([], [], color="tab:blue", lw=1, label="last observation used (the level reached)"),
               Line2D([], [], color="0.4", ls=":", lw=0.9, label="detected onset"),
               Line2D([], [], color="tab:green", ls="--", lw=0.9, label="labelled onset")]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    _savefig(fig, path)
    plt.close(fig)
    missing = [TITLE.get(k, k) for k in state.cfg["models"] if k not in examples]
    which = ("the same demonstration for every model type" if same and len(kinds) > 1 else
             f"{TITLE.get(kinds[0], kinds[0])} only" if len(kinds) == 1 else
             "no demonstration was registered at every level by every model type, so each block shows its own")
    if missing:
        which += (f"; {' and '.join(missing)} registered no {examples[kinds[0]]['label']} demonstration at every "
                  "level in this run")
    return (f"IV-D: the online predictor on one held-out {examples[kinds[0]]['label']} demonstration "
            f"({which}); columns: the prediction made when the selected model's phase reached "
            f"{', '.join(f'{round(l * 100)} %' for l in levels)}; rows: the first {D} of {len(joints)} joints. "
            "Orange: the mean of the selected model conditioned on what was observed, with its 95 % band; "
            "titles: the selected model, its posterior probability and the normalised innovation squared of the "
            "last conditioning.")
