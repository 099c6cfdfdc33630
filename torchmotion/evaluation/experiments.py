"""The study's experiments (section IV) as inter-subject cross-validation runs, with baselines.

For every fold (one subject, or one trial, held out) and every model type (PPCA, ProMP):

1. the training demonstrations of each motion are aligned (:func:`torchmotion.align.align_demos`) and learned
   into a database (:meth:`MotionDatabase.from_aligned`), cached for the run;
2. the held-out raw recordings are played through :meth:`MotionPredictor.run` (all streams of the fold in one
   batch);
3. IV-A: detected onsets against the labelled ones (:mod:`.metrics` rules);
   IV-B: the IEKF from the labelled onset of every demonstration with its true model, the 10-observation MHE and
   the full-horizon MHE benchmark (:mod:`.phase_runs`);
   IV-C/D: at 20/50/80 % the selected model and the prediction of the rest of the motion, against the baselines
   on the same instances (:mod:`.instances`);
   IV-E: lifting with onset and phase switched off, against a squat + stoop + lift database (:mod:`.lifting`).

The per-instance records are pooled into the tables of :mod:`.report`.
"""

from __future__ import annotations

import dataclasses
import platform
import time
from dataclasses import dataclass, field

import torch

from torchmotion.evaluation.folds import FoldData, make_folds
from torchmotion._progress import Stopwatch, log
from torchmotion._progress import progress as progress_bar

__all__ = ["learn_database", "online_config", "run_streams", "run_experiments", "RunState"]


def learn_database(train: dict[str, list[torch.Tensor]], kind: str, cfg: dict, rate: float, joint_names,
                   align_methods: dict[str, str] | None = None, align_cache: dict | None = None, fold: str = ""):
    """Align each motion's demonstrations and learn one model per motion.

    Args:
        train: label -> demonstrations (T_i, D).
        kind: ``"ppca"`` or ``"promp"``.
        cfg: the evaluation config (``align`` and ``models`` blocks are used).
        align_methods: per-label override of ``align.method`` (lifting is resampled linearly, as in the study).
        align_cache: ``{(fold, label, method): (values, durations)}`` reused across model types of a fold
            (alignment does not depend on the model; it is the expensive part of learning).
        fold: the fold's name, the cache key.

    Returns:
        A :class:`torchmotion.models.MotionDatabase` with the labels in the order of ``train``.
    """
    from torchmotion.align import align_demos
    from torchmotion.models import MotionDatabase

    n = int(cfg["align"]["n_samples"])
    aligned = {}
    for label, demos in train.items():
        method = (align_methods or {}).get(label, cfg["align"]["method"])
        key = (fold, label, method)
        if align_cache is None or key not in align_cache:
            clock = Stopwatch()
            a = align_demos([d.to(torch.float64) for d in demos], rate, method=method, n_samples=n)
            log.info("fold %s: aligned %d %s demonstrations (%s) in %s", fold, len(demos), label, method, clock)
            if align_cache is None:
                aligned[label] = (a.values, a.durations)
                continue
            align_cache[key] = (a.values, a.durations)
        aligned[label] = align_cache[key]
    return MotionDatabase.from_aligned(aligned, model=kind, joint_names=tuple(joint_names), rate=rate,
                                       **dict(cfg["models"][kind] or {}))


def online_config(cfg: dict):
    """``OnlineConfig`` from the config's ``online`` block (its own defaults are the study's settings)."""
    from torchmotion.online import OnlineConfig

    try:
        return OnlineConfig(**dict(cfg.get("online") or {}))
    except TypeError as error:
        from torchmotion.evaluation.config import ConfigError

        raise ConfigError(f"{cfg['_path']}: online: {error}") from None


def run_streams(db, streams, ocfg, levels) -> tuple[list[dict], float]:
    """Play the streams through one batched :class:`MotionPredictor`, step by step.

    Streams are padded to a common length by repeating their last sample; each result is cut back to its own
    length (streams are independent, so the padding cannot change what happened before it). Whenever the
    selected model's phase of an active motion first reaches a level, the predictor's own conditioned latent
    distribution ``(mu, Sigma)`` is kept (a *snapshot*): the framework's prediction at that instance is exactly
    what the running predictor would output.

    Returns:
        Per stream a dict of tensors ``active (T,)``, ``detected (T,)``, ``onset (T,)``, ``phase (T, M)``, ``speed (T, M)``,
        ``log_posterior (T, M)``, ``selected (T,)`` and ``snapshots`` {(onset, level): {...}}; and the wall
        time of one batched step divided by the number of streams, in seconds.
    """
    from torchmotion.online import MotionPredictor

    dtype = db.models[0].prior_mean.dtype
    lengths = [s.values.shape[0] for s in streams]
    T, B = max(lengths), len(streams)
    Y = torch.stack([torch.cat([s.values, s.values[-1:].expand(T - s.values.shape[0], -1)]) for s in streams]).to(dtype)
    predictor = MotionPredictor(db, ocfg)
    lv = torch.tensor([float(x) for x in levels], dtype=dtype)
    done = torch.zeros(B, len(lv), dtype=torch.bool)
    snapshots: list[dict] = [{} for _ in streams]
    keep = ("active", "detected", "onset", "phase", "speed", "log_posterior", "selected")
    trace = {name: [] for name in keep}
    step_time = 0.0
    with torch.no_grad():
        state = predictor.initial_state(B)
        for t in range(T):
            t0 = time.perf_counter()
            out, state = predictor.step(Y[:, t], state)
            step_time += time.perf_counter() - t0
            for name in keep:
                trace[name].append(getattr(out, name))
            done = done & ~out.detected[:, None]
            sel = out.selected.clamp_min(0)
            phase_sel = torch.nan_to_num(out.phase.gather(-1, sel[:, None])[:, 0], nan=-1.0)
            hit = out.active[:, None] & (phase_sel[:, None] >= lv[None, :] - 1e-9) & ~done
            for b, j in torch.nonzero(hit).tolist():
                # the latent posterior is kept per model (B, M, m) (or for the selected one only, (B, m))
                mu, Sigma = state.mu[b], state.Sigma[b]
                if mu.dim() == 2:
                    mu, Sigma = mu[sel[b]], Sigma[sel[b]]
                snapshots[b][(int(out.onset[b]), float(lv[j]))] = {
                    "t": t, "selected": int(sel[b]), "mu": mu.clone(), "Sigma": Sigma.clone(),
                    "speed": float(out.speed[b, sel[b]]), "onset_time": float(out.motion_start[b]),
                    "nis": float(out.nis[b]), "log_posterior": out.log_posterior[b].clone(),
                    "belief_points": _belief_points(predictor, state, b, int(sel[b]))}
            done = done | hit
    stacked = {name: torch.stack(trace[name], 0) for name in keep}  # (T, B, ...)
    results = []
    for b, n in enumerate(lengths):
        r = {name: stacked[name][:n, b] for name in keep}
        r["snapshots"] = {k: v for k, v in snapshots[b].items() if v["t"] < n}
        results.append(r)
    return results, step_time / (T * B)


def _belief_points(predictor, state, b: int, sel: int) -> dict | None:
    """The phase belief's most probable points of stream ``b``'s selected model, as the forecast's mixture takes
    them (:meth:`MotionPredictor.predict`): absolute origins (input samples), speeds and normalised weights."""
    log_w = state.log_belief[b, sel]
    if not log_w.shape[-1]:
        return None
    K = max(1, min(int(predictor.config.belief_forecast_points), log_w.shape[-1]))
    top_w, top = log_w.topk(K)
    grid = predictor.belief_grid
    return {"origin": (float(state.onset_clock[b]) + grid.origin[top].double()).tolist(),
            "speed": grid.speed[top].double().tolist(), "weight": torch.softmax(top_w.double(), 0).tolist()}


@dataclass
class RunState:
    """Everything a run produced, per model type: records for the tables, curves for the figures."""

    cfg: dict
    info: dict
    onset: dict = field(default_factory=dict)  # kind -> list of OnsetCounts
    phase_runs: dict = field(default_factory=dict)  # kind -> list of run dicts
    instances: dict = field(default_factory=dict)  # kind -> list of instance dicts
    lifting: dict = field(default_factory=dict)  # kind -> list of instance dicts
    timing: dict = field(default_factory=dict)  # kind -> name -> list of seconds
    examples: dict = field(default_factory=dict)  # kind -> {(fold, trial, segment): Fig. 4 data of a demonstration}
    figure_captions: dict = field(default_factory=dict)  # figure file -> caption (written by report.write_figures)
    seconds: float = 0.0
    cpu_seconds: float = 0.0
    compare: dict = field(default_factory=dict)  # phase method -> RunState of the same streams (compare_phase)
    calibration: dict = field(default_factory=dict)  # kind -> fold -> the fitted band parameter (calibrate:)

    def time(self, kind: str, name: str, seconds: float, count: int = 1) -> None:
        entry = self.timing.setdefault(kind, {}).setdefault(name, [0.0, 0])
        entry[0] += seconds
        entry[1] += count


def run_experiments(cfg: dict, progress: bool = True, data=None) -> RunState:
    """Run every enabled experiment of the config over all folds and model types.

    Args:
        cfg: a config from :func:`torchmotion.evaluation.config.load_config`.
        progress: draw the stderr progress bar over folds (False: none; True: as
            :func:`torchmotion._progress.show_progress` decides, by default when stderr is a terminal).
        data: an already loaded dataset (tests); default loads the config's.
    """
    # The predictor's steps are many tiny ops: intra-op threads only add synchronisation (20x slower measured on
    # a loaded 2-core machine), so the run uses one thread and restores the caller's setting afterwards.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _run(cfg, progress, data)
    finally:
        torch.set_num_threads(threads)


def _run(cfg: dict, progress: bool, data) -> RunState:
    from torchmotion.evaluation.instances import evaluate_streams
    from torchmotion.evaluation.lifting import evaluate_lifting
    from torchmotion.evaluation.phase_runs import evaluate_phase_runs

    torch.manual_seed(int(cfg.get("seed", 0)))
    start, cpu_start = time.perf_counter(), time.process_time()
    calibrate = bool(cfg["calibrate"]["enabled"])
    folds, info = make_folds(cfg, data, inner=calibrate)
    state = RunState(cfg, info)
    ocfg = online_config(cfg)
    kinds = list(cfg["models"])
    ev = cfg["evaluation"]
    cache: dict = {}  # learned databases per (fold, model type, labels)
    aligned: dict = {}  # aligned demonstrations per (fold, label, method), shared by the model types
    # the compared phase estimates: scored on the same streams without the NN-DTW baseline (it depends on the
    # prefix only, the config's own run has it)
    alt_cfg = dict(cfg, evaluation=dict(ev, baselines=[b for b in ev["baselines"] if b != "nn_dtw"]))
    state.compare = {p: RunState(alt_cfg, info) for p in ev.get("compare_phase") or [] if p != ocfg.phase}
    n_streams = sum(len(f.streams) for f in folds)
    log.info("evaluating %s: %d fold%s x %s, %d held-out stream%s", cfg["name"], len(folds),
             "" if len(folds) == 1 else "s", " and ".join(kinds), n_streams, "" if n_streams == 1 else "s")
    bar = progress_bar(total=len(folds) * len(kinds), desc=f"evaluate {cfg['name']}", unit="fold-model",
                       enabled=progress)

    def stage(fold, kind, what):
        bar.set_postfix_str(f"fold {fold.name} {kind}: {what}")

    for number, fold in enumerate(folds, 1):
        clock = Stopwatch()
        for kind in kinds:
            key = (fold.name, kind, tuple(sorted(fold.train)))
            if key not in cache:
                stage(fold, kind, "aligning and learning")
                t0 = time.perf_counter()
                cache[key] = learn_database(fold.train, kind, cfg, info["rate"], info["joints"],
                                            align_cache=aligned, fold=fold.name)
                state.time(kind, "learn_database", time.perf_counter() - t0)
            db = cache[key]
            if fold.streams:
                fold_ocfg = ocfg
                if calibrate:  # the bands fitted on the inner subject, applied to this fold's held-out one
                    stage(fold, kind, "calibrating the bands")
                    t0 = time.perf_counter()
                    fold_ocfg = calibrate_fold(state, kind, fold, ocfg, aligned)
                    state.time(kind, "calibration", time.perf_counter() - t0)
                stage(fold, kind, f"{len(fold.streams)} streams")
                outputs, per_sample = run_streams(db, fold.streams, fold_ocfg, ev["levels"])
                state.time(kind, "predictor_step", per_sample)
                evaluate_streams(state, kind, fold, db, outputs, fold_ocfg)
                for phase, alt in state.compare.items():
                    stage(fold, kind, f"streams, phase {phase}")
                    alt_ocfg = dataclasses.replace(ocfg, phase=phase)
                    alt_outputs, alt_step = run_streams(db, fold.streams, alt_ocfg, ev["levels"])
                    alt.time(kind, "predictor_step", alt_step)
                    evaluate_streams(alt, kind, fold, db, alt_outputs, alt_ocfg)
                if ev.get("iekf_runs", True):
                    stage(fold, kind, "IEKF/MHE phase runs")
                    evaluate_phase_runs(state, kind, fold, db, ocfg)
            if ev.get("lifting", True) and info["lift_labels"] and fold.lift_test and fold.lift_train:
                stage(fold, kind, "lifting")
                key3 = (fold.name, kind, "lifting")
                if key3 not in cache:
                    cache[key3] = _lifting_database(fold, kind, cfg, info, aligned)
                evaluate_lifting(state, kind, fold, cache[key3], ocfg)
            bar.update()
        log.info("fold %s (%d/%d) done in %s", fold.name, number, len(folds), clock)
    bar.close()
    state.seconds = time.perf_counter() - start
    state.cpu_seconds = time.process_time() - cpu_start  # wall time on a shared machine overstates the cost
    return state


def calibrate_fold(state: RunState, kind: str, fold: FoldData, ocfg, align_cache: dict):
    """``ocfg`` with the band parameter fitted on ``fold.inner`` (learned without the fold's held-out subject, the
    inner subject's streams played through the predictor: :mod:`torchmotion.evaluation.calibration`); the fit is
    kept in ``state.calibration[kind][fold.name]``. An inner subject with no registered instance leaves the
    bands as they are (recorded as such)."""
    from torchmotion.evaluation.calibration import DEFAULT_GROWTHS, fit_bands, forecast_samples
    from torchmotion.evaluation.config import ConfigError

    cfg, info, c = state.cfg, state.info, state.cfg["calibrate"]
    ev = cfg["evaluation"]
    inner = fold.inner
    if inner is None or not inner.streams:
        raise ConfigError(f"{cfg['_path']}: calibrate.enabled needs a third {cfg['cv']} to calibrate on beside "
                          f"fold {fold.name!r}'s training and held-out ones; this data set has "
                          f"{info.get('possible_folds', 0)}")
    levels = [float(x) for x in (c["levels"] or ev["levels"])]
    db = learn_database(inner.train, kind, cfg, info["rate"], info["joints"], align_cache=align_cache,
                        fold=inner.name)
    outputs, _ = run_streams(db, inner.streams, ocfg, levels)
    samples = forecast_samples(db, inner.streams, outputs, levels, float(info["rate"]), int(ev["onset_tolerance"]),
                               int(ev["end_slack"]))
    record = {"inner": inner.name, "elements": len(samples)}
    if not len(samples):
        log.warning("fold %s %s: no registered instance on the calibration subject %s; bands left as they are",
                    fold.name, kind, inner.name)
        state.calibration.setdefault(kind, {})[fold.name] = record
        return ocfg
    knots, scale, growth = fit_bands(samples, levels, c["nominal"], c["weights"],
                                     growths=DEFAULT_GROWTHS if c["growth"] else (0.0,))
    record.update(knots=list(knots), scale=list(scale), growth=list(growth))
    state.calibration.setdefault(kind, {})[fold.name] = record
    log.info("fold %s %s: bands calibrated on %s (%d elements): scale %s, growth %s /s", fold.name, kind,
             inner.name, len(samples), [round(x, 2) for x in scale], growth)
    return dataclasses.replace(ocfg, band_knots=knots, band_scale=scale, band_growth=growth)


def _lifting_database(fold: FoldData, kind: str, cfg: dict, info: dict, align_cache: dict):
    """Squat and stoop as formatted for the main experiments, plus one lift model from all lifting heights.

    The study segmented lifts by box velocity and resampled them to equal length: linear alignment here.
    """
    train = dict(fold.train)
    train["lift"] = fold.lift_train
    return learn_database(train, kind, cfg, info["rate"], info["joints"], align_methods={"lift": "linear"},
                          align_cache=align_cache, fold=fold.name)


def versions() -> dict:
    import sys

    import torchmotion

    return {"python": sys.version.split()[0], "torch": torch.__version__, "torchmotion": torchmotion.__version__,
            "platform": platform.platform()}
