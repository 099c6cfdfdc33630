"""IV-B: phase-speed estimation from the labelled onset of every held-out demonstration.

As in the study, the demonstrations are cut out at their labelled onset (so the onset detector plays no part)
and the phase-speed filter of their true model runs over them sample by sample: the IEKF
(:func:`torchmotion.functional.phase_filter.iekf_phase_update`), the moving-horizon estimator over the last 10
observations (arrival cost: the previous estimate with variance ``P0``), and the full-horizon MHE as the
benchmark curve. A run fails when the IEKF's phase at the last sample is below ``failure_phase``.
All demonstrations of one label in a fold run as one batch.

The IEKF alone tracks the *prior* mean of the true model (the phase module on its own, as in the study's
IV-B). Inside the framework the selected model's filter tracks its *conditioned* mean (DESIGN.md 4), so the
same demonstrations are also played through the :class:`MotionPredictor` started at the labelled onset (its
state set to "active since the first sample", onset detection skipped), and the true model's phase is scored
by the same rule (``predictor_final_phase``).
"""

from __future__ import annotations

import time

import torch

from torchmotion.evaluation import metrics as M

__all__ = ["evaluate_phase_runs", "model_mean_fn", "filter_settings"]


def model_mean_fn(model):
    """``s (*S) -> (m(s), m'(s)) (*S, D)`` of one model; phases clamped to [0, 1] (masked horizon entries)."""

    def fn(s: torch.Tensor):
        s = s.clamp(0.0, 1.0)
        shape = s.shape
        flat = s.reshape(-1)
        m, dm = model.mean(flat), model.mean_derivative(flat)
        return m.reshape(*shape, -1), dm.reshape(*shape, -1)

    return fn


def filter_settings(ocfg, model) -> dict:
    """``Q``, ``P0``, ``v0`` and ``R = (scale sigma_avg)^2`` as the online predictor uses them."""
    q, p0, v0, r_scale = ocfg.process_noise, ocfg.initial_variance, ocfg.initial_speed, ocfg.noise_scale
    with torch.no_grad():
        r = (float(r_scale) * model.sigma_avg()) ** 2
    return {"Q": float(q), "P0": float(p0), "v0": float(v0), "R": r.reshape(1)}


def evaluate_phase_runs(state, kind: str, fold, db, ocfg) -> None:
    from torchmotion.functional.phase_filter import iekf_phase_update

    ev = state.cfg["evaluation"]
    rate = float(state.info["rate"])
    names = list(db.names)
    runs = state.phase_runs.setdefault(kind, [])
    by_label: dict[str, list] = {}
    for stream in fold.streams:
        for start, end, label in stream.segments:
            by_label.setdefault(label, []).append((stream, start, end))
    for label, items in by_label.items():
        model = db.models[names.index(label)]
        dtype = model.prior_mean.dtype
        fs = filter_settings(ocfg, model)
        mean_fn = model_mean_fn(model)
        duration = model.duration.reshape(1).to(dtype)
        lengths = [e - s for _, s, e in items]
        L = max(lengths)
        Y = torch.stack([torch.cat([st.values[s:e], st.values[e - 1 : e].expand(L - (e - s), -1)]) for st, s, e in items])
        Y = Y.to(dtype)
        mask = torch.arange(L)[None, :] < torch.tensor(lengths)[:, None]
        elapsed = (torch.arange(L, dtype=dtype) / rate)[None, :].expand(len(items), -1)
        with torch.no_grad():
            v = torch.full((len(items), 1), fs["v0"], dtype=dtype)
            P = torch.full((len(items), 1), fs["P0"], dtype=dtype)
            speeds, phases = [], []
            t0 = time.perf_counter()
            for n in range(L):
                res = iekf_phase_update(v, P, elapsed[:, n], Y[:, n], mean_fn, duration, fs["R"], fs["Q"])
                v, P = res.speed, res.variance
                speeds.append(v[:, 0])
                phases.append(res.phase[:, 0])
            state.time(kind, "iekf_update", time.perf_counter() - t0, L)
            speed, phase = torch.stack(speeds, 1), torch.stack(phases, 1)
            mhe = full = None
            if ev.get("mhe", True):
                mhe, full = _mhe_curves(state, kind, Y, elapsed, mask, mean_fn, duration, fs)
        for b, (stream, start, end) in enumerate(items):
            n = lengths[b]
            run = {"fold": fold.name, "trial": stream.trial, "label": label, "start": start,
                   "speed": speed[b, :n].float(), "phase": phase[b, :n].float(),
                   "final_phase": float(phase[b, n - 1])}
            run["failed"] = M.iekf_success(torch.tensor([run["final_phase"]]), float(ev["failure_phase"])).failures == 1
            if mhe is not None:
                run["mhe_speed"], run["full_speed"] = mhe[b, :n].float(), full[b, :n].float()
                run["dist_iekf"] = float(M.cumulative_distance(speed[b, :n], full[b, :n]))
                run["dist_mhe"] = float(M.cumulative_distance(mhe[b, :n], full[b, :n]))
            runs.append(run)
    _predictor_runs(fold, db, ocfg, runs[len(runs) - sum(len(v) for v in by_label.values()):], by_label)


def _predictor_runs(fold, db, ocfg, runs, by_label) -> None:
    """The true model's phase when the full predictor starts at the labelled onset (see module docstring)."""
    from torchmotion.online import MotionPredictor

    items = [(label, st, s, e) for label, its in by_label.items() for st, s, e in its]
    if not items:
        return
    names = list(db.names)
    predictor = MotionPredictor(db, ocfg)
    dtype = predictor.tables.prior_mean.dtype
    L = max(e - s for _, _, s, e in items)
    Y = torch.stack([torch.cat([st.values[s:e], st.values[e - 1 : e].expand(L - (e - s), -1)])
                     for _, st, s, e in items]).to(dtype)
    true = torch.tensor([names.index(label) for label, *_ in items])
    state = predictor.initial_state(len(items))
    # "inside a motion since sample 0", the true model selected; the latent posteriors stay at their priors
    state = state._replace(active=torch.ones(len(items), dtype=torch.bool), selected=true)
    with torch.no_grad():
        out = predictor.run(Y, state)
    phase = out.phase.gather(-1, true[:, None, None].expand(-1, L, 1))[..., 0]
    for b, (run, (_, _, s, e)) in enumerate(zip(runs, items)):
        p = phase[b, : e - s]
        seen = p[torch.isfinite(p)]
        # after the motion ended (phase 1) the predictor is idle and reports NaN: the last value counts
        run["predictor_final_phase"] = float(seen[-1]) if seen.numel() else float("nan")


def _mhe_curves(state, kind, Y, elapsed, mask, mean_fn, duration, fs, horizon: int = 10):
    from torchmotion.functional.mhe import mhe_phase_speed

    Bn, L, _ = Y.shape
    v = torch.full((Bn, 1), fs["v0"], dtype=Y.dtype)
    out = []
    t0 = time.perf_counter()
    for n in range(L):
        lo = max(0, n - horizon + 1)
        win_mask = mask[:, lo : n + 1]
        v = mhe_phase_speed(elapsed[:, lo : n + 1], Y[:, lo : n + 1], win_mask, mean_fn, duration, fs["R"], v,
                            fs["P0"])
        out.append(v[:, 0])
    state.time(kind, "mhe10_estimate", time.perf_counter() - t0, L)
    # The benchmark: at every n the MHE over all observations 0..n with the arrival cost (v0, P0) at the onset.
    # Solved sample by sample, each problem started from the previous solution (the objective and its bounded
    # minimiser are those of functional.mhe.full_horizon_mhe; warm starts only cut the Gauss-Newton iterations,
    # which makes the T problems ~40x cheaper than solving them all from v0 at once).
    t0 = time.perf_counter()
    v = torch.full((Bn, 1), fs["v0"], dtype=Y.dtype)
    prior = torch.full((Bn, 1), fs["v0"], dtype=Y.dtype)
    full = []
    for n in range(L):
        v = mhe_phase_speed(elapsed[:, : n + 1], Y[:, : n + 1], mask[:, : n + 1], mean_fn, duration, fs["R"], prior,
                            fs["P0"], init=v)
        full.append(v[:, 0])
    state.time(kind, "full_mhe_curve", time.perf_counter() - t0, 1)
    return torch.stack(out, 1), torch.stack(full, 1)
