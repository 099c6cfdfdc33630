"""How much the data say about the motion early on: intent with the true onset and true phase, on every fold.

Run:  .venv/bin/python benchmarks/intent_ceiling.py --config configs/paper.yaml [--kind ppca] [--folds 8]
(8 folds of paper_like: ~20 s per model type on a 2-core machine)

For every held-out labelled motion and progress level, each model's eq. 4 log-density of the samples from the
labelled onset up to the level, at the data set's true phase (no onset or phase estimate at all), picks the motion;
beside it the nearest-neighbour DTW of the same prefix (the report's NN-DTW, but from the labelled onset). Then the
separation of the two first models' means per joint at phases 0, 0.1, ..., 1: ``d' = |m_a - m_b| / sqrt((v_a + v_b) / 2)``
with their marginal variances. Where d' stays below ~0.3 on every joint the prefix barely tells the motions apart,
and no recogniser can be far above chance there.
"""

from __future__ import annotations

import argparse

import torch

from torchmotion.evaluation.baselines import nearest_neighbour_intent
from torchmotion.evaluation.config import load_config
from torchmotion.evaluation.experiments import learn_database
from torchmotion.evaluation.folds import make_folds

LEVELS = (0.1, 0.2, 0.3, 0.5, 0.8)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--config", default="configs/paper.yaml")
    parser.add_argument("--kind", default="ppca", choices=("ppca", "promp"))
    parser.add_argument("--folds", type=int, default=None, help="the first n held-out subjects (default: all)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg = load_config(args.config)
    cfg["evaluation"]["folds"] = args.folds
    folds, info = make_folds(cfg)
    true_phase = {level: [] for level in LEVELS}
    nn_dtw = {level: [] for level in LEVELS}
    separation = []
    for fold in folds:
        train = {k: v for k, v in fold.train.items() if k in info["labels"]}
        db = learn_database(train, args.kind, cfg, info["rate"], info["joints"])
        names, dtype = list(db.names), db.models[0].prior_mean.dtype
        demos = [d for label in train for d in train[label]]
        demo_labels = [label for label in train for _ in train[label]]
        for stream in fold.streams:
            Y = stream.values.to(dtype)
            for k, (start, end, label) in enumerate(stream.segments):
                phase = stream.true_phase(k).to(dtype).clamp(0, 1)
                for level in LEVELS:
                    c = int(torch.nonzero(phase >= level)[0]) + 1
                    scores = torch.stack([m.log_prob(Y[start:start + c], phase[:c]) for m in db.models])
                    true_phase[level].append(names[int(scores.argmax())] == label)
                    nn_dtw[level].append(nearest_neighbour_intent(Y[start:start + c], demos, demo_labels, 2) == label)
        s = torch.linspace(0, 1, 11, dtype=dtype)[None]
        (ma, va), (mb, vb) = (m.predict_mean_var(s) for m in db.models[:2])
        separation.append(((ma - mb).abs() / ((va + vb) / 2).sqrt())[0])

    def pct(hits):
        return f"{100.0 * sum(hits) / len(hits):.1f}"

    print(f"{args.config}, {args.kind}, {len(folds)} folds, {len(true_phase[LEVELS[0]])} labelled motions")
    print("level                " + "  ".join(f"{level:>5.0%}" for level in LEVELS))
    print("true phase           " + "  ".join(f"{pct(true_phase[level]):>5}" for level in LEVELS))
    print("NN-DTW (true onset) " + "  ".join(f"{pct(nn_dtw[level]):>5}" for level in LEVELS))
    d = torch.stack(separation).mean(0)  # (11, D), averaged over folds
    print(f"d' of {names[0]} against {names[1]} per joint ({', '.join(info['joints'])}), mean over folds:")
    for i in range(d.shape[0]):
        print(f"  phase {i / 10:.1f}: " + "  ".join(f"{float(x):.2f}" for x in d[i]))


if __name__ == "__main__":
    main()
