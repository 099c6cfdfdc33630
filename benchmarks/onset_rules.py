"""Onsets found, false onsets and onset error of the predictor over every fold of a config, for OnlineConfig overrides.

Run:  .venv/bin/python benchmarks/onset_rules.py --config configs/paper.yaml --kind ppca onset_posture=absolute
(8 folds of paper_like: ~1 min per setting on a 2-core machine)

The predictor runs as in the evaluation (learn_database on each fold's training subjects, run_streams over its
held-out streams); a detection counts as found (P+) inside a labelled motion or up to ``onset_tolerance`` samples
before it (metrics.onset_counts), as in the report's table I.
"""

from __future__ import annotations

import argparse
import time

import torch
import yaml

from torchmotion.evaluation import metrics
from torchmotion.evaluation.config import load_config
from torchmotion.evaluation.experiments import learn_database, online_config, run_streams
from torchmotion.evaluation.folds import make_folds


def _override(cfg: dict, items: list[str]) -> dict:
    """The config with ``name=value`` items (values read as YAML) merged into its ``online`` block; the library's
    own check of the block (``online_config``) then refuses unknown fields and bad values."""
    online = dict(cfg.get("online") or {})
    for item in items:
        name, _, text = item.partition("=")
        online[name] = yaml.safe_load(text)
    return {**cfg, "online": online}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--config", default="configs/paper.yaml")
    parser.add_argument("--kind", default="ppca", choices=("ppca", "promp"))
    parser.add_argument("overrides", nargs="*", help="OnlineConfig fields, name=value")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg = _override(load_config(args.config), args.overrides)
    folds, info = make_folds(cfg)
    ocfg = online_config(cfg)
    tolerance = int(cfg["evaluation"]["onset_tolerance"])
    total, errors, clock = None, [], time.perf_counter()
    for fold in folds:
        train = {k: v for k, v in fold.train.items() if k in info["labels"]}
        db = learn_database(train, args.kind, cfg, info["rate"], info["joints"])
        outputs, _ = run_streams(db, fold.streams, ocfg, [0.2])
        for stream, out in zip(fold.streams, outputs):
            found = [int(out["onset"][t]) for t in torch.nonzero(out["detected"]).reshape(-1).tolist()]
            segments = [(s, e) for s, e, _ in stream.segments]
            counts = metrics.onset_counts(found, segments, tolerance)
            total = counts if total is None else total + counts
            errors += [d - s for (s, _), d in zip(segments, metrics.match_onsets(found, segments, tolerance))
                       if d is not None]
    print(f"{args.config} {args.kind} {' '.join(args.overrides) or '(config as is)'}: "
          f"{total.true_positives} of {total.n_segments} found ({total.p_plus:.1f} %), "
          f"{total.false_positives} false, mean error {sum(errors) / max(len(errors), 1):+.1f} samples "
          f"({time.perf_counter() - clock:.0f} s)")


if __name__ == "__main__":
    main()
