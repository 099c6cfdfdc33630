"""``torchmotion evaluate --config CONFIG [--quick] [--out DIR]``: the study's experiments with baselines.

Learns PPCA and ProMP databases per cross-validation fold, plays the held-out recordings through the online
predictor, and writes ``report.md``, ``results.json`` and figures into DIR (default ``reports/<config name>``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

DEFAULT_CONFIG = "configs/paper.yaml"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=DEFAULT_CONFIG,
                        help=f"YAML experiment config, relative to the current directory (default {DEFAULT_CONFIG}; "
                             "when that file is absent the built-in paper defaults are used)")
    parser.add_argument("--quick", action="store_true", help="reduced run (the config's quick block): under two minutes")
    parser.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)  # the test suite's smoke run
    parser.add_argument("--out", default=None, help="output folder (default reports/<config name>)")
    parser.add_argument("--no-progress", action="store_true", help="do not draw the progress bar on stderr")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument("--tuned", default=None, metavar="FILE",
                        help="a file written by `torchmotion export`: its tuned online values (Q, P0, R scale, "
                             "rho_cond^2, gamma) replace the config's online block; the models are still learned "
                             "per fold")


def _tuned_online_values(path: str) -> dict:
    """The OnlineConfig values of an exported file (a plain database file has none: an error here)."""
    import dataclasses

    from torchmotion.online import OnlineConfig
    from torchmotion.training.export import load_tuned  # plain torch: no Lightning is imported

    _, tuned = load_tuned(path)
    defaults = OnlineConfig()
    values = {f.name: getattr(tuned, f.name) for f in dataclasses.fields(OnlineConfig)
              if getattr(tuned, f.name) != getattr(defaults, f.name)}
    if not values:
        raise ValueError(f"{path}: holds no tuned online values (not written by `torchmotion export`?)")
    return values


def run(args: argparse.Namespace) -> int:
    from torchmotion._cli import check_output_folder
    from torchmotion.cli import CLIError
    from torchmotion.evaluation.config import ConfigError, load_config

    config = args.config
    if config == DEFAULT_CONFIG and not Path(config).is_file():
        config = None  # outside a checkout: the built-in defaults are configs/paper.yaml's settings
    mode = "tiny" if args.tiny else "quick" if args.quick else None
    try:
        cfg = load_config(config, mode=mode)
        if args.tuned:
            cfg["online"] = {**(cfg.get("online") or {}), **_tuned_online_values(args.tuned)}
            cfg["_tuned"] = str(Path(args.tuned).resolve())
    except (ConfigError, ValueError, FileNotFoundError) as error:
        raise CLIError(str(error)) from None
    out = check_output_folder(args.out if args.out else str(Path("reports") / cfg["name"]))

    from torchmotion.evaluation.experiments import run_experiments
    from torchmotion.evaluation.report import write_report

    try:
        state = run_experiments(cfg, progress=not args.no_progress)
    except (ConfigError, FileNotFoundError) as error:
        raise CLIError(str(error)) from None
    summary = write_report(state, out, figures=False if args.no_figures else None)
    print(f"wrote {out / 'report.md'}, {out / 'results.json'}" +
          (f" and {len(summary['figures'])} figures" if summary["figures"] else "") +
          f" ({state.seconds:.0f} s)", file=sys.stdout)
    return 0
