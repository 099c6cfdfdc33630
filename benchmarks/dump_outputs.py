"""Dump every output of the online predictor over held-out paper_like streams, and compare two dumps.

A change that must not move results (a refactor, a fast path, a loader check) is checked by dumping before and
after it and comparing::

    python benchmarks/dump_outputs.py --out /tmp/before.pt            # on the old tree
    python benchmarks/dump_outputs.py --out /tmp/after.pt --compare /tmp/before.pt

What is dumped: for each model type (PPCA, ProMP) and each of the first ``--folds`` leave-one-subject-out folds of
``paper_like(seed=0)``, a database learned on the training subjects (linear time normalisation: alignment does not
touch the online step and is the slow part), and every ``StepOutput`` field of ``MotionPredictor.run`` over the
held-out subject's recordings, batched (so the batched code paths run), plus the one of them with the most onsets
found, alone (the single-stream paths, through a motion). The comparison prints, per field, whether the two dumps
are bit-identical and otherwise the largest difference, and exits 1 when a field differs beyond ``--rtol``.
Both dumps must come from the same generator and settings (the dump records them and the comparison checks).
"""

from __future__ import annotations

import argparse
import sys
import time

import torch

from torchmotion.align import align_demos
from torchmotion.datasets import paper_like
from torchmotion.models import MotionDatabase
from torchmotion.online import MotionPredictor, OnlineConfig


def dump(folds: int, max_streams: int, kinds: tuple[str, ...] = ("ppca", "promp")) -> dict:
    data = paper_like(seed=0)
    out: dict = {"settings": {"folds": folds, "max_streams": max_streams, "kinds": list(kinds),
                              "dataset": "paper_like(seed=0)"}}
    for k, fold in enumerate(data.leave_one_subject_out()):
        if k >= folds:
            break
        for kind in kinds:
            aligned = {}
            for label in ("squat", "stoop"):
                demos = [d.values for d in fold.train.demonstrations(label=label)]
                a = align_demos(demos, rate=data.rate, method="linear", n_samples=100)
                aligned[label] = (a.values, a.durations)
            db = MotionDatabase.from_aligned(aligned, model=kind, joint_names=data.joint_names, rate=data.rate)
            predictor = MotionPredictor(db, OnlineConfig())
            streams = [r.values for r in fold.test.recordings[:max_streams]]
            T = max(s.shape[0] for s in streams)
            Y = torch.stack([torch.cat([s, s[-1:].expand(T - s.shape[0], -1)]) for s in streams])
            with torch.no_grad():
                batched = predictor.run(Y.to(db.models[0].prior_mean.dtype))
                # the single-stream paths through a motion: the recording with the most onsets found (the study's
                # rule finds only some of paper_like's, so the first recording may have none)
                best = int(batched.detected.sum(-1).argmax())
                single = predictor.run(streams[best][None].to(db.models[0].prior_mean.dtype))
            out[f"fold{k}/{kind}/batched"] = batched._asdict()
            out[f"fold{k}/{kind}/single"] = single._asdict()
    return out


def compare(new: dict, ref: dict, rtol: float) -> int:
    if new["settings"] != ref["settings"]:
        print(f"the dumps were made with other settings: {new['settings']} against {ref['settings']}")
        return 2
    worst_rel, identical, fields = 0.0, 0, 0
    for key in (k for k in ref if k != "settings"):
        for name, want in ref[key].items():
            have = new[key][name]
            fields += 1
            if want.shape != have.shape or want.dtype != have.dtype:
                print(f"{key}.{name}: shape/dtype {tuple(have.shape)} {have.dtype} against {tuple(want.shape)} {want.dtype}")
                worst_rel = float("inf")
                continue
            same_bits = torch.equal(want.view(torch.uint8) if want.is_floating_point() else want,
                                    have.view(torch.uint8) if have.is_floating_point() else have)
            if same_bits:
                identical += 1
                continue
            if not want.is_floating_point():
                diff = int((want != have).sum())
                print(f"{key}.{name}: {diff} of {want.numel()} entries differ")
                worst_rel = float("inf")
                continue
            nan_differs = int((want.isnan() != have.isnan()).sum())
            w, h = want.nan_to_num(0.0).double(), have.nan_to_num(0.0).double()
            rel = float(((w - h).abs() / w.abs().clamp_min(1e-12)).amax())
            worst_rel = max(worst_rel, rel if not nan_differs else float("inf"))
            print(f"{key}.{name}: max |diff| {float((w - h).abs().amax()):.3g}, max relative {rel:.3g}, "
                  f"NaN pattern differs at {nan_differs}")
    print(f"{identical} of {fields} fields bit-identical; worst relative difference {worst_rel:.3g}")
    return 0 if worst_rel <= rtol else 1


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    parser.add_argument("--out", required=True, help="where to write this tree's dump (.pt)")
    parser.add_argument("--compare", default=None, help="a dump to compare with (made on another tree)")
    parser.add_argument("--folds", type=int, default=2, help="how many folds (default 2)")
    parser.add_argument("--max-streams", type=int, default=8, help="held-out recordings per fold (default 8)")
    parser.add_argument("--rtol", type=float, default=0.0, help="largest relative difference accepted (default 0)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    result = dump(args.folds, args.max_streams)
    torch.save(result, args.out)
    print(f"dumped {len(result) - 1} runs to {args.out} in {time.perf_counter() - t0:.1f} s")
    if args.compare:
        return compare(result, torch.load(args.compare, weights_only=True), args.rtol)
    return 0


if __name__ == "__main__":
    sys.exit(main())
