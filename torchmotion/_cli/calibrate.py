"""``torchmotion calibrate --config CONFIG --out BANDS.json [--subject S]``: the forecast's bands for deployment.

Learns each model type on every subject but one (``--subject``, default the config's last), plays that subject's raw
streams through the online predictor and fits the band parameter there (as the evaluation's ``calibrate:`` block
does per fold: :mod:`torchmotion.evaluation.calibration`). Writes per model type the ``online:`` values
(``band_knots``, ``band_scale``, ``band_growth``) with the calibration subject, the element count and the
coverage at 50 / 80 / 95 / 99 % on that subject before and after (in-sample: the evaluation reports held-out).
"""

from __future__ import annotations

import argparse
import json


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default="configs/paper.yaml", help="YAML experiment config (evaluation format; "
                        "its calibrate block sets the levels, nominal levels, weights and growth)")
    parser.add_argument("--out", required=True, help="JSON file to write, e.g. runs/bands.json")
    parser.add_argument("--subject", default=None, help="the subject (cv group) to calibrate on (default: the last)")
    parser.add_argument("--quick", action="store_true", help="the config's quick block")
    parser.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)  # the test suite's smoke run


CONFIG_KEYS = None
CONFIG_EXAMPLE = "--calibrate.nominal '[0.5, 0.95]' --calibrate.weights '[1, 1]'"


def base_config(args: argparse.Namespace) -> dict:
    from torchmotion.evaluation.config import load_config

    return load_config(args.config, mode="tiny" if args.tiny else "quick" if args.quick else None)


def check_outputs(args: argparse.Namespace) -> None:
    from torchmotion._cli import check_output_file

    if args.out is not None:
        check_output_file(args.out)


def _coverage(samples, scale: float, growth: float) -> dict:
    """Percent inside the band of each nominal level of the report, with the band parameter ``(scale, growth)``."""
    from torchmotion.evaluation.calibration import coverage_grid
    from torchmotion.evaluation.metrics import NOMINAL

    return {str(q): round(100 * float(x), 2) for q, x in zip(NOMINAL, coverage_grid(samples, [scale], growth,
                                                                                      NOMINAL)[0])}


def run(args: argparse.Namespace) -> int:
    import torch

    from torchmotion._progress import Stopwatch
    from torchmotion.cli import CLIError
    from torchmotion.evaluation.calibration import DEFAULT_GROWTHS, select_samples, fit_bands, forecast_samples
    from torchmotion.evaluation.config import ConfigError
    from torchmotion.evaluation.experiments import learn_database, online_config, run_streams
    from torchmotion.evaluation.folds import make_folds
    from torchmotion.evaluation.report import atomic_write_text

    clock = Stopwatch()
    cfg = dict(args.cfg, evaluation=dict(args.cfg["evaluation"], folds=None))  # every subject can be the one
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # many tiny ops (see run_experiments)
    try:
        folds, info = make_folds(cfg)
        names = [f.name for f in folds]
        subject = args.subject if args.subject is not None else names[-1]
        if subject not in names:
            raise ConfigError(f"--subject {subject!r}: not a {cfg['cv']} of the data set; present: {names}")
        fold = folds[names.index(subject)]
        ocfg = online_config(cfg)
        c, ev = cfg["calibrate"], cfg["evaluation"]
        levels = [float(x) for x in (c["levels"] or ev["levels"])]
        result = {"config": cfg["_path"], "subject": subject, "levels": levels, "models": {}}
        for kind in cfg["models"]:
            db = learn_database(fold.train, kind, cfg, info["rate"], info["joints"], fold=fold.name)
            outputs, _ = run_streams(db, fold.streams, ocfg, levels)
            samples = forecast_samples(db, fold.streams, outputs, levels, float(info["rate"]),
                                       int(ev["onset_tolerance"]), int(ev["end_slack"]))
            if not len(samples):
                raise ConfigError(f"{cfg['_path']}: no instance of subject {subject!r} was registered by the "
                                  f"{kind} predictor: nothing to calibrate on")
            knots, scale, growth = fit_bands(samples, levels, c["nominal"], c["weights"],
                                             growths=DEFAULT_GROWTHS if c["growth"] else (0.0,))
            per_level = {}
            for k, a, b in zip(knots, scale, growth):
                sub = select_samples(samples, (samples.level - k).abs() < 1e-9)
                per_level[str(k)] = {"before": _coverage(sub, 1.0, 0.0), "after": _coverage(sub, a, b)}
            result["models"][kind] = {"online": {"band_knots": list(knots), "band_scale": list(scale),
                                                 "band_growth": list(growth)},
                                      "elements": len(samples), "coverage_pct_in_sample": per_level}
    except (ConfigError, FileNotFoundError) as error:
        raise CLIError(str(error)) from None
    finally:
        torch.set_num_threads(threads)
    atomic_write_text(args.out, json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out} (bands calibrated on {subject}) in {clock}")
    return 0
