"""From a config to cross-validation folds: training demonstrations per label, held-out raw streams.

Three kinds of data arrive here:

* datasets whose recordings carry labelled segments of single demonstrations (the embedded ``paper_like``):
  the segments are the formatted training demonstrations and the ground truth of the held-out streams;
* raw trials without repetition labels (OpenCap): each trial's repetitions are segmented by DTW against one
  manually segmented reference repetition per motion (``segmentation.references``), as in paper III-A-1;
* routines labelled in blocks of several repetitions (CMU): one reference repetition per exercise and subject
  is cut from that subject's first block of it (length = the block's first autocorrelation peak) and the blocks
  are segmented by DTW.

Folds leave one subject out (``cv: subject``) or, for single-subject sets, one trial out (``cv: trial``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from torchmotion.evaluation.config import ConfigError, resolve_root

__all__ = ["Stream", "FoldData", "load_dataset", "make_folds", "autocorrelation_period"]


@dataclass
class Stream:
    """A held-out raw recording played as the live stream, with its ground truth."""

    values: torch.Tensor  # (T, D)
    segments: list[tuple[int, int, str]]  # labelled demonstrations (start, end exclusive, label)
    phase: torch.Tensor | None  # (T,) true phase inside segments (synthetic data), NaN elsewhere
    subject: str
    trial: str

    def true_phase(self, k: int) -> torch.Tensor:
        """True phase of segment ``k``: the data set's own where known, else linear in time (0 -> 1)."""
        start, end, _ = self.segments[k]
        if self.phase is not None:
            p = self.phase[start:end].to(torch.float64)
            if torch.isfinite(p).all():
                return p
        return torch.linspace(0.0, 1.0, end - start, dtype=torch.float64)


@dataclass
class FoldData:
    name: str  # the held-out subject or trial
    train: dict[str, list[torch.Tensor]]  # label -> demonstrations (T_i, D)
    streams: list[Stream]
    lift_train: list[torch.Tensor] = field(default_factory=list)
    lift_test: list[torch.Tensor] = field(default_factory=list)
    inner: "FoldData | None" = None  # the calibration fold inside the training groups (make_folds(inner=True))


def load_dataset(cfg: dict):
    """The config's dataset with its joints selected. Errors name the config and what was expected."""
    from torchmotion import datasets

    ds = cfg["dataset"]
    root = resolve_root(cfg)
    options = dict(ds.get("options") or {})
    name = ds["name"]
    try:
        if name == "paper_like":
            data = datasets.paper_like(**options)
        elif name == "opencap_expert1":
            if root is None:
                raise ConfigError(
                    f"{cfg['_path']}: opencap-expert1 recordings not found; set dataset.root or TORCHMOTION_DATA"
                )
            options.setdefault("columns", cfg.get("joints"))
            data = datasets.opencap_expert1(root, **options)
        elif name == "cmu_mocap6":
            data = datasets.cmu_mocap6(root, **options)  # root None = the shipped subset
        else:
            data = datasets.load(name, root=root, **options)
    except TypeError as error:
        raise ConfigError(f"{cfg['_path']}: dataset.options {options} rejected by {name}: {error}") from None
    if cfg.get("joints"):
        data = data.select(list(cfg["joints"]))
    return data


def autocorrelation_period(values: torch.Tensor, rate: float, low_s: float, high_s: float) -> int:
    """Dominant period (samples) of a repetitive block: the highest autocorrelation peak in ``[low, high]`` s.

    Shape:
        values (T, D) -> int.
    """
    x = values.to(torch.float64)
    x = x - x.mean(0)
    n = x.shape[0]
    spectrum = torch.fft.rfft(x, n=2 * n, dim=0)
    ac = torch.fft.irfft(spectrum * spectrum.conj(), dim=0)[:n].sum(-1)
    lo, hi = max(1, int(low_s * rate)), min(n - 2, int(high_s * rate))
    if hi <= lo:
        return max(1, min(n, int(high_s * rate)))
    ac = ac / ac[0].clamp_min(1e-12)
    # the first clear local maximum (a multiple of the period peaks too, often higher)
    peaks = [k for k in range(lo, hi + 1) if ac[k] >= ac[k - 1] and ac[k] >= ac[k + 1] and ac[k] > 0.3]
    return peaks[0] if peaks else lo + int(torch.argmax(ac[lo : hi + 1]))


def _dtw_segments(recording_values: torch.Tensor, reference: torch.Tensor, rate: float,
                  options: dict | None = None) -> list[tuple[int, int]]:
    """Repetitions of ``reference`` inside a raw recording by subsequence DTW (paper III-A-1).

    Overlapping matches keep the earlier one (the segmenter's matches are sorted by start).
    """
    from torchmotion.align import segment

    kept: list[tuple[int, int]] = []
    for m in segment(recording_values.to(torch.float64), reference.to(torch.float64), **(options or {})):
        s, e = int(m.start), int(m.end)
        if e - s >= 2 and (not kept or s >= kept[-1][1]):
            kept.append((s, e))
    return kept


def make_folds(cfg: dict, data=None, inner: bool = False) -> tuple[list[FoldData], dict]:
    """Cross-validation folds of the config's dataset, limited by ``evaluation.folds/max_*``.

    With ``inner``, each fold also carries ``inner``: a fold inside its training groups (the next group of the full
    protocol held out, learned on the remaining ones), on which the forecast's bands are calibrated; None when
    there are fewer than 3 groups.

    Returns:
        ``(folds, info)`` with ``info`` describing the data (labels, joints, rate, counts).
    """
    data = data if data is not None else load_dataset(cfg)
    ev = cfg["evaluation"]
    seg_cfg = cfg.get("segmentation") or None
    recordings = list(data.recordings)
    rate = float(data.rate)
    labels = list(cfg["labels"])

    auto = labels == ["auto"]
    if seg_cfg and seg_cfg.get("references"):
        recordings = _segment_trials(cfg, recordings, rate)
    elif seg_cfg and seg_cfg.get("reference") == "autocorrelation":
        labels = _present_for_all_subjects(recordings) if auto else labels
        recordings = _segment_blocks(cfg, recordings, rate, labels)
    if auto:
        labels = _present_for_all_subjects(recordings)
    need = max([2] + [int(o.get("n_latent", 0)) + 2 for k, o in cfg["models"].items() if k == "ppca" and o])
    dropped: dict[str, int] = {}
    if auto:
        # "every motion present for all subjects" that the segmentation found often enough to learn from
        # in every fold; the others are named in the report
        key0 = (lambda r: r.subject) if cfg["cv"] == "subject" else (lambda r: f"{r.subject}/{r.trial}")
        for label in list(labels):
            per = {}
            for r in recordings:
                per[key0(r)] = per.get(key0(r), 0) + sum(s.label == label for s in r.segments)
            total = sum(per.values())
            fewest = min(total - n for n in per.values())
            if fewest < need:
                dropped[label] = fewest
        labels = [x for x in labels if x not in dropped]
    lift = set(cfg.get("lift_labels") or []) if ev.get("lifting", True) else set()

    key = (lambda r: r.subject) if cfg["cv"] == "subject" else (lambda r: f"{r.subject}/{r.trial}")
    groups = list(dict.fromkeys(key(r) for r in recordings if any(s.label in labels for s in r.segments)))
    n_groups = len(groups)  # the folds of the full protocol; evaluation.folds (--quick) runs the first few
    all_groups = list(groups)
    if ev.get("folds"):
        if cfg["cv"] == "trial":  # a trial holds one motion: take the first folds of each motion in turn
            first = {key(r): next(s.label for s in r.segments if s.label in labels) for r in recordings
                     if any(s.label in labels for s in r.segments)}
            groups = _interleave(groups, first.get)
        groups = groups[: int(ev["folds"])]

    def split(name, held_out: set, tested) -> FoldData:
        """Train on the groups outside ``held_out``; test on the streams of group ``tested``."""
        train = {label: [] for label in labels}
        lift_train, lift_test, streams = [], [], []
        for r in recordings:
            held, test = key(r) in held_out, key(r) == tested
            for s in r.segments:
                demo = r.values[s.start : s.end]
                if s.label in labels and not held:
                    train[s.label].append(demo)
                elif s.label in lift:
                    if test:
                        lift_test.append((demo, s.label))
                    elif not held:
                        lift_train.append(demo)
            segs = [(s.start, s.end, s.label) for s in r.segments if s.label in labels]
            if test and segs:
                streams.append(Stream(r.values, segs, r.phase, r.subject, r.trial))
        if ev.get("max_recordings"):
            # balanced over motions: the first recording of each label in turn
            streams = _interleave(streams, lambda st: st.segments[0][2])[: int(ev["max_recordings"])]
            lift_test = _interleave(lift_test, lambda item: item[1])[: int(ev["max_recordings"])]
        lift_test = [demo for demo, _ in lift_test]
        if ev.get("max_train_demos"):
            n = int(ev["max_train_demos"])
            train = {k: v[:n] for k, v in train.items()}
            lift_train = lift_train[:n]
        missing = [k for k, v in train.items() if len(v) < need]
        if missing:
            raise ConfigError(f"{cfg['_path']}: fold {name!r} has fewer than {need} training demonstrations of "
                              f"{missing} ({ {k: len(train[k]) for k in missing} })")
        return FoldData(name, train, streams, lift_train, lift_test)

    folds = []
    for g in groups:
        fold = split(g, {g}, g)
        if inner and len(all_groups) > 2:
            # the next group of the full protocol (cyclically): learned on the others, never the outer one
            h = all_groups[(all_groups.index(g) + 1) % len(all_groups)]
            fold.inner = split(f"{h} (calibration, fold {g})", {g, h}, h)
            fold.inner.lift_train, fold.inner.lift_test = [], []
        folds.append(fold)
    if not folds:
        raise ConfigError(f"{cfg['_path']}: no recording holds any of the labels {labels}; present: {data.labels}")
    info = {
        "dataset": data.name,
        "labels": labels,
        "dropped_labels": dropped,
        "lift_labels": sorted(lift),
        "joints": list(data.joint_names),
        "rate": rate,
        "folds": [f.name for f in folds],
        "possible_folds": n_groups,
        "streams": sum(len(f.streams) for f in folds),
        "test_demonstrations": sum(len(s.segments) for f in folds for s in f.streams),
    }
    return folds, info


def _interleave(items: list, key) -> list:
    """Reorder so that consecutive items cycle through the groups of ``key`` (order kept inside a group)."""
    groups: dict = {}
    for item in items:
        groups.setdefault(key(item), []).append(item)
    out, queues = [], list(groups.values())
    while any(queues):
        for q in queues:
            if q:
                out.append(q.pop(0))
    return out


def _present_for_all_subjects(recordings) -> list[str]:
    subjects = {r.subject for r in recordings}
    per = {}
    for r in recordings:
        for s in r.segments:
            per.setdefault(s.label, set()).add(r.subject)
    return sorted(label for label, subs in per.items() if subs == subjects)


def _segment_trials(cfg: dict, recordings, rate: float):
    """OpenCap: label each trial by file name, segment its repetitions by DTW from one reference."""
    import dataclasses

    from torchmotion.data import Segment

    seg = cfg["segmentation"]
    by_trial = {r.trial: r for r in recordings}
    out = []
    for label, trials in seg["trials"].items():
        ref_cfg = seg["references"][label]
        if ref_cfg["trial"] not in by_trial:
            raise ConfigError(f"{cfg['_path']}: reference trial {ref_cfg['trial']!r} not found; have {sorted(by_trial)}")
        ref_rec = by_trial[ref_cfg["trial"]]
        a, b = int(round(ref_cfg["start"] * rate)), int(round(ref_cfg["end"] * rate))
        reference = ref_rec.values[a:b]
        for trial in trials:
            if trial not in by_trial:
                raise ConfigError(f"{cfg['_path']}: segmentation.trials.{label}: trial {trial!r} not in {sorted(by_trial)}")
            r = by_trial[trial]
            segments = [Segment(s, e, label) for s, e in _dtw_segments(r.values, reference, rate, seg.get("options"))]
            out.append(dataclasses.replace(r, segments=segments, phase=None))
    return out


def _segment_blocks(cfg: dict, recordings, rate: float, labels: list[str]):
    """CMU: split each labelled block into repetitions by DTW against one reference repetition per exercise."""
    import dataclasses

    from torchmotion.data import Segment

    seg = cfg["segmentation"]
    references: dict[tuple[str, str], torch.Tensor] = {}
    for r in recordings:  # per subject, the first block of each exercise, in recording order
        for s in r.segments:
            if s.label in labels and (r.subject, s.label) not in references:
                block = r.values[s.start : s.end]
                period = autocorrelation_period(block, rate, seg.get("min_period_s", 0.6), seg.get("max_period_s", 3.0))
                references[(r.subject, s.label)] = block[:period]
    out = []
    for r in recordings:
        segments = []
        for s in r.segments:
            if (r.subject, s.label) not in references:
                continue
            block = r.values[s.start : s.end]
            for a, b in _dtw_segments(block, references[(r.subject, s.label)], rate, seg.get("options")):
                segments.append(Segment(s.start + a, s.start + b, s.label))
        out.append(dataclasses.replace(r, segments=segments, phase=None))
    return out

