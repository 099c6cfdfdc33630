"""Diagnose the two big gaps of ``configs/paper.yaml``: intent below chance at 20 %, and ~25 % missed onsets.

Run:  .venv/bin/python benchmarks/diagnose_gaps.py [--folds 2] [--align ltw_nlaaf|linear] [--kind ppca|promp]
(2 folds with the config's LTW + NLAAF alignment: ~2-3 min on a 2-core machine; linear: ~15 s per fold)

Everything goes through the library's public functions (learn_database, run_streams = MotionPredictor,
functional.intent, functional.streaming_dtw, the paper_like dataset); no library code is changed.

1. Intent at 20 %: for every registered 20 % instance of the held-out streams, the intent log-likelihood of
   both models on the same (<= 30) observations is recomputed with the phases taken from
   (a) the predictor's own per-model IEKF speeds (what it does), (b) the dataset's true phase for both models,
   (c) one common phase for both (the mean of the two IEKF phases), (d) true onset + true phase, observed
   up to the true 20 % sample (no onset or phase error at all), and (e/f) the speed of each model maximised
   / marginalised over a grid under its N(1, P0) prior on the same prefix (a fix that needs no library change).
   The log-density is split into Mahalanobis and log-determinant parts (does the broader model win?).
2. Onsets: for each labelled demonstration, the windowed DTW (X = 30) of every check window (every 10
   samples) from the labelled onset to its end against each model's mean, with the r1/r2/r3 rule relaxed one
   condition at a time: which condition rejects the missed ones; whether the predictor was still busy with an
   earlier motion; per label, tag (pick_up / put_down) and box-held trial.
"""

from __future__ import annotations

import argparse
import math
import time
from collections import defaultdict
from pathlib import Path

import torch

from torchmotion.datasets import paper_like
from torchmotion.evaluation import metrics as M
from torchmotion.evaluation.config import load_config
from torchmotion.evaluation.experiments import learn_database, online_config, run_streams
from torchmotion.evaluation.folds import make_folds
from torchmotion.functional.intent import evenly_spread, intent_log_posterior
from torchmotion.functional.streaming_dtw import BIG, streaming_dtw_match, streaming_dtw_update
from torchmotion.online import MotionPredictor

ROOT = Path(__file__).resolve().parents[1]
LEVEL = 0.2


def log_lik_parts(model, y, s):
    """log p(y | model at phases s) and its Mahalanobis / log-det parts (float64)."""
    dist = model.marginal(s.clamp(0, 1).to(model.prior_mean.dtype))
    flat = y.reshape(-1).to(model.prior_mean.dtype)
    lp = float(dist.log_prob(flat))
    cov = dist.covariance_matrix
    logdet = float(torch.linalg.slogdet(cov)[1])
    maha = -2 * lp - logdet - flat.numel() * math.log(2 * math.pi)
    return lp, maha, logdet


def intent_instances(db, fold, outputs, meta, ocfg, rate, slack=50, tol=30):
    names = list(db.names)
    P0 = float(ocfg.initial_variance)
    v_grid = torch.linspace(0.6, 1.6, 101, dtype=torch.float64)
    log_prior_v = -0.5 * (v_grid - 1) ** 2 / P0
    rows = []
    for stream, out in zip(fold.streams, outputs):
        detections = [int(out["onset"][t]) for t in torch.nonzero(out["detected"]).reshape(-1).tolist()]
        matched = M.match_onsets(detections, [(s, e) for s, e, _ in stream.segments], tol)
        Y = stream.values.to(torch.float64)
        phase_true = stream.phase.to(torch.float64)
        for k, ((start, end, label), det) in enumerate(zip(stream.segments, matched)):
            tag = meta[(stream.subject, stream.trial)][k]
            rec = {"label": label, "tag": tag}
            # (d) true onset, true phase, observed up to the true 20 % sample
            tp = stream.true_phase(k)
            c = int(torch.nonzero(tp >= LEVEL).reshape(-1)[0])
            idx, mask = evenly_spread(torch.tensor(start), torch.tensor(start + c), ocfg.max_intent_obs)
            idx = idx[mask]
            rec["d"] = [log_lik_parts(m, Y[idx], phase_true[idx]) for m in db.models]
            snap = None if det is None else out["snapshots"].get((det, LEVEL))
            if snap is None or not snap["t"] < end + slack:
                rec["registered"] = False
                rows.append(rec)
                continue
            rec["registered"] = True
            t, onset_clock = snap["t"], snap["onset_time"]
            rec["selected"] = names[snap["selected"]]
            speed = out["speed"][t].to(torch.float64)  # (M,) the predictor's IEKF speeds
            first = int(math.ceil(onset_clock))
            idx, mask = evenly_spread(torch.tensor(first), torch.tensor(t), ocfg.max_intent_obs)
            idx = idx[mask]
            y = Y[idx]
            t_obs = ((idx.to(torch.float64) - onset_clock) / rate).clamp_min(0)
            s_est = [(speed[a] * t_obs / float(m.duration)).clamp(0, 1) for a, m in enumerate(db.models)]
            ptrue = phase_true[idx]
            ptrue = torch.where(torch.isnan(ptrue), torch.where(idx < start, 0.0, 1.0).to(torch.float64), ptrue)
            s_common = 0.5 * (s_est[0] + s_est[1])
            rec["a"] = [log_lik_parts(m, y, s_est[a]) for a, m in enumerate(db.models)]
            rec["b"] = [log_lik_parts(m, y, ptrue) for m in db.models]
            rec["c"] = [log_lik_parts(m, y, s_common) for m in db.models]
            rec["phase_est"] = [float(s[-1]) for s in s_est]
            rec["phase_true"] = float(ptrue[-1])
            rec["onset_offset"] = onset_clock - start
            rec["snap_lp"] = snap["log_posterior"].double()
            # (e/f) each model's speed profiled / marginalised over a grid under N(1, P0), same prefix
            prof, marg = [], []
            for m in db.models:
                s = (v_grid[:, None] * t_obs[None, :] / float(m.duration)).clamp(0, 1)
                lp = m.log_prob(y.expand(len(v_grid), -1, -1).to(m.prior_mean.dtype), s.to(m.prior_mean.dtype)).double()
                prof.append(float((lp + log_prior_v).max()))
                marg.append(float(torch.logsumexp(lp + log_prior_v, 0)))
            rec["e"], rec["f"] = prof, marg
            # (g) the IEKF speeds, but time counted from the labelled onset (the onset offset removed)
            t_lab = ((idx.to(torch.float64) - start) / rate).clamp_min(0)
            rec["g"] = [log_lik_parts(m, y, (speed[a] * t_lab / float(m.duration)).clamp(0, 1))
                        for a, m in enumerate(db.models)]
            # (h) fix without labels: marginalise each model over its speed (N(1, P0)) and a shift of the time
            # origin of -40..+10 samples (uniform): the onset's own uncertainty enters the likelihood
            marg2 = []
            for m in db.models:
                terms = []
                for shift in range(-40, 11, 2):
                    ts = ((idx.to(torch.float64) - onset_clock - shift) / rate).clamp_min(0)
                    s = (v_grid[:, None] * ts[None, :] / float(m.duration)).clamp(0, 1)
                    lp = m.log_prob(y.expand(len(v_grid), -1, -1).to(m.prior_mean.dtype),
                                    s.to(m.prior_mean.dtype)).double()
                    terms.append(lp + log_prior_v)
                marg2.append(float(torch.logsumexp(torch.cat(terms), 0)))
            rec["h"] = marg2
            rows.append(rec)
    return rows


def onset_windows(db, fold, outputs, meta, ocfg, tol=30):
    """Per labelled demonstration: best costs over its check windows under the relaxed onset rules."""
    tables = MotionPredictor(db, ocfg).tables
    ref, ref_mask = tables.reference.double(), tables.reference_mask
    X, every = ocfg.window, ocfg.every
    r1, r2, r3 = ocfg.r1, ocfg.r2, ocfg.r3(tables.n_joints, tables.joint_spread)
    rows = []
    for stream, out in zip(fold.streams, outputs):
        Y = stream.values.to(torch.float64)
        detections = [int(out["onset"][t]) for t in torch.nonzero(out["detected"]).reshape(-1).tolist()]
        matched = M.match_onsets(detections, [(s, e) for s, e, _ in stream.segments], tol)
        for k, ((start, end, label), det) in enumerate(zip(stream.segments, matched)):
            # check counts c (multiples of `every`) whose window ends inside the labelled segment
            counts = [c for c in range(((start + X) // every) * every, end + 1, every) if c - X >= start - tol]
            W = len(counts)
            rows_ = torch.full((W, ref.shape[0], X, ref.shape[1]), BIG, dtype=torch.float64)
            cnt = torch.tensor(counts)
            for i in range(X):  # feed the 30 samples of every window at once
                index = cnt - X + i
                rows_ = streaming_dtw_update(rows_, Y[index], ref, torch.remainder(index, X), ref_mask)
            res = {}
            for name, (a, b, c3) in {"rule": (r1, r2, r3), "r1r2": (r1, r2, BIG), "r2r3": (-1, r2, r3),
                                     "r1r3": (r1, -1, r3), "none": (-1, -1, BIG)}.items():
                mt = streaming_dtw_match(rows_, cnt, a, b, c3)
                res[name] = float(mt.cost.min())  # best over windows and models
                if name == "r1r2":
                    res["r1r2_model"] = db.names[int(mt.cost.min(0).values.argmin())]
            a = db.names.index(label)
            dev = (Y[start:start + X] - ref[a, :X]).mean(0)  # (D,) mean deviation from the model's start
            busy_from_earlier = bool(out["active"][start]) and int(out["onset"][start]) < start - tol
            busy_info = (start - int(out["onset"][start]), float(torch.nan_to_num(out["phase"][start], nan=-1).max())) \
                if busy_from_earlier else None
            rows.append({"label": label, "tag": meta[(stream.subject, stream.trial)][k], "found": det is not None,
                         "held": meta[(stream.subject, stream.trial, "held")], "busy": busy_from_earlier, "busy_info": busy_info, "T_nom": float(db.models[a].duration) * tables.rate, "dev": dev.tolist(), **res,
                         "r3": r3})
    return rows


def pct(x, n):
    return f"{100.0 * x / max(n, 1):5.1f}"


def intent_tables(rows, names):
    reg = [r for r in rows if r["registered"]]
    print(f"\n## 1. Intent at {int(LEVEL * 100)} % ({len(reg)} registered instances; (d) on all {len(rows)})\n")
    print("| phases used | accuracy % | squat acc % | stoop acc % | chose squat % |")
    print("|---|---|---|---|---|")
    variants = [("a", "(a) IEKF per model (predictor)"), ("b", "(b) true phase, both models"),
                ("c", "(c) common phase (mean of IEKF)"), ("e", "(e) speed profiled, N(1,P0) prior"),
                ("f", "(f) speed marginalised, N(1,P0)"), ("g", "(g) IEKF speeds, time from labelled onset"),
                ("h", "(h) speed + onset shift marginalised"), ("d", "(d) true onset + true phase (all demos)")]
    for key, title in variants:
        rs = rows if key == "d" else reg
        choice = []
        for r in rs:
            v = r[key]
            ll = [x[0] if isinstance(x, tuple) else x for x in v]
            choice.append(names[int(torch.tensor(ll).argmax())])
        ok = [c == r["label"] for c, r in zip(choice, rs)]
        per = {lab: [o for o, r in zip(ok, rs) if r["label"] == lab] for lab in names}
        print(f"| {title} | {pct(sum(ok), len(ok))} | {pct(sum(per[names[0]]), len(per[names[0]]))} | "
              f"{pct(sum(per[names[1]]), len(per[names[1]]))} | {pct(sum(c == names[0] for c in choice), len(choice))} |")
    sel_ok = [r["selected"] == r["label"] for r in reg]
    print(f"\npredictor's own selection at the snapshot: {pct(sum(sel_ok), len(sel_ok))} % "
          f"(recomputed (a) agrees with the snapshot posterior on "
          f"{pct(sum(int(torch.tensor([x[0] for x in r['a']]).argmax()) == int(r['snap_lp'].argmax()) for r in reg), len(reg))} %)")
    print("\nPer true label, means over registered instances (model order: " + ", ".join(names) + "):\n")
    print("| true label | n | IEKF phase (squat, stoop) | true phase | onset offset (samples) | "
          "(a) dMaha sq-st | (a) dlogdet sq-st | (b) dMaha | (b) dlogdet | (d) dMaha | (d) dlogdet |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for lab in names:
        rs = [r for r in reg if r["label"] == lab]
        if not rs:
            continue
        mean = lambda f: sum(f(r) for r in rs) / len(rs)
        dd = lambda key, part: mean(lambda r: r[key][0][part] - r[key][1][part])
        alls = [r for r in rows if r["label"] == lab]
        d_m = sum(r["d"][0][1] - r["d"][1][1] for r in alls) / len(alls)
        d_l = sum(r["d"][0][2] - r["d"][1][2] for r in alls) / len(alls)
        print(f"| {lab} | {len(rs)} | {mean(lambda r: r['phase_est'][0]):.3f}, {mean(lambda r: r['phase_est'][1]):.3f} | "
              f"{mean(lambda r: r['phase_true']):.3f} | {mean(lambda r: r['onset_offset']):+.1f} | "
              f"{dd('a', 1):+.1f} | {dd('a', 2):+.1f} | {dd('b', 1):+.1f} | {dd('b', 2):+.1f} | {d_m:+.1f} | {d_l:+.1f} |")
    print("\n(log p = -(Maha + logdet + n D log 2 pi)/2: a negative dMaha / dlogdet favours squat.)")


def mean_dev(rs):
    D = len(rs[0]["dev"])
    return ", ".join(f"{sum(r['dev'][d] for r in rs) / len(rs):+.1f}" for d in range(D))


def onset_tables(rows):
    print(f"\n## 2. Onsets ({len(rows)} labelled demonstrations; r3 = {rows[0]['r3']:.0f})\n")
    print("| group | n | missed % | missed & busy with earlier motion | missed & no window passes r1+r2 | "
          "missed & best r1r2 cost >= r3 | median best r1r2 cost missed / found | found if r3 x2 (offline) | "
          "mean offset at onset vs model start (deg, per joint) |")
    print("|---|---|---|---|---|---|---|---|---|")
    groups = defaultdict(list)
    for r in rows:
        groups["all"].append(r)
        groups[f"{r['label']}"].append(r)
        groups[f"{r['tag']}"].append(r)
        groups[f"{r['label']} {r['tag']}"].append(r)
        groups["box-held trial" if r["held"] else "normal trial"].append(r)
        groups[("box-held " if r["held"] else "normal ") + r["tag"]].append(r)
    for g, rs in groups.items():
        missed = [r for r in rs if not r["found"]]
        busy = sum(r["busy"] for r in missed)
        no_r12 = sum(r["r1r2"] >= BIG for r in missed)
        over = sum(r["r1r2"] < BIG and r["r1r2"] >= r["r3"] for r in missed)
        med = lambda xs: sorted(xs)[len(xs) // 2] if xs else float("nan")
        c_m = med([r["r1r2"] for r in missed if r["r1r2"] < BIG])
        c_f = med([r["r1r2"] for r in rs if r["found"] and r["r1r2"] < BIG])
        x2 = sum(r["found"] or (r["r1r2"] < 2 * r["r3"] and not r["busy"]) for r in rs)
        print(f"| {g} | {len(rs)} | {pct(len(missed), len(rs))} | {busy} | {no_r12} | {over} | {c_m:.0f} / {c_f:.0f} | "
              f"{pct(x2, len(rs))} | {mean_dev(rs)} |")
    missed = [r for r in rows if not r["found"]]
    print("\nMissed: best cost under r1+r2 per winning model: "
          + ", ".join(f"{m} {sum(r['r1r2_model'] == m for r in missed)}" for m in sorted({r['r1r2_model'] for r in rows})))
    print("Missed: best cost without r1 (r2+r3 only) below r3: "
          f"{sum(r['r2r3'] < r['r3'] for r in missed)}; without r2 (r1+r3): {sum(r['r1r3'] < r['r3'] for r in missed)}; "
          f"unconstrained min cost below r3: {sum(r['none'] < r['r3'] for r in missed)} of {len(missed)}")
    busy = [r for r in missed if r["busy"]]
    if busy:
        print("Missed while busy: samples since the earlier motion's onset / its label's T_nom (samples), highest "
              "model phase then: " + "; ".join(f"{r['busy_info'][0]}/{r['T_nom']:.0f}, {r['busy_info'][1]:.2f}"
                                                 for r in busy))


def onset_rate(cfg, folds, dbs, ocfg, meta):
    """Predictor rerun with an online-config change: P+ % and intent accuracy at 20 % of the registered."""
    found = total = reg = correct = fp = 0
    for fold, db in zip(folds, dbs):
        outputs, _ = run_streams(db, fold.streams, ocfg, [LEVEL])
        for stream, out in zip(fold.streams, outputs):
            dets = [int(out["onset"][t]) for t in torch.nonzero(out["detected"]).reshape(-1).tolist()]
            matched = M.match_onsets(dets, [(s, e) for s, e, _ in stream.segments], 30)
            fp += M.onset_counts(dets, [(s, e) for s, e, _ in stream.segments], 30).false_positives
            for (start, end, label), det in zip(stream.segments, matched):
                total += 1
                found += det is not None
                snap = None if det is None else out["snapshots"].get((det, LEVEL))
                if snap is not None and snap["t"] < end + 50:
                    reg += 1
                    correct += db.names[snap["selected"]] == label
    return found, total, reg, correct, fp


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0], allow_abbrev=False)
    parser.add_argument("--folds", type=int, default=2)
    parser.add_argument("--align", default="ltw_nlaaf", help="ltw_nlaaf (the config's) or linear (faster)")
    parser.add_argument("--kind", default="ppca", choices=["ppca", "promp"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    cfg = load_config(ROOT / "configs" / "paper.yaml")
    cfg["align"]["method"] = args.align
    cfg["evaluation"]["folds"] = args.folds
    data = paper_like(seed=0)
    meta = {}
    for r in data.recordings:
        meta[(r.subject, r.trial)] = [seg.tag for seg in r.segments]
        meta[(r.subject, r.trial, "held")] = bool(r.meta.get("box_held_at_start", False))
    folds, info = make_folds(cfg, data)
    ocfg = online_config(cfg)
    rate = float(info["rate"])
    print(f"# diagnose_gaps: {args.kind}, {len(folds)} folds ({', '.join(f.name for f in folds)}), "
          f"alignment {args.align}, online {ocfg.window=}, {ocfg.q_deg=}")
    intent_rows, onset_rows, dbs = [], [], []
    for fold in folds:
        db = learn_database(fold.train, args.kind, cfg, rate, info["joints"])
        dbs.append(db)
        outputs, _ = run_streams(db, fold.streams, ocfg, [LEVEL])
        intent_rows += intent_instances(db, fold, outputs, meta, ocfg, rate)
        onset_rows += onset_windows(db, fold, outputs, meta, ocfg)
    names = list(dbs[0].names)
    intent_tables(intent_rows, names)
    onset_tables(onset_rows)
    print("\n## 3. Predictor rerun with one online change (same folds, databases)\n")
    print("| online config | onsets found % | false positives | registered | intent acc. at 20 % |")
    print("|---|---|---|---|---|")
    for title, o in [("study (q = 8 deg, r3 = X||q||^2)", ocfg),
                     ("q = 8 sqrt2 deg (r3 x 2: symmetric2 counts diagonal steps twice)", ocfg.replace(q_deg=8 * math.sqrt(2))),
                     ("max_duration_factor 1.5 -> 1.15", ocfg.replace(max_duration_factor=1.15)),
                     ("both", ocfg.replace(q_deg=8 * math.sqrt(2), max_duration_factor=1.15))]:
        f, n, reg, c, fp = onset_rate(cfg, folds, dbs, o, meta)
        print(f"| {title} | {pct(f, n)} ({f}/{n}) | {fp} | {reg} | {pct(c, reg)} |")
    print(f"\nrun time {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
