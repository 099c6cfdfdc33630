"""``torchmotion evaluate --config CONFIG [--quick] [--out DIR] [--online.q_deg 12 ...]``: the study's experiments.

Learns PPCA and ProMP databases per cross-validation fold, plays the held-out recordings through the online
predictor, and writes ``report.md``, ``results.json`` and figures into DIR (default ``runs/<config name>``, an
untracked folder: running the README leaves the clone clean; ``bash reports/make_reports.sh`` refreshes the
committed reports). Every config key is also an option (``--evaluation.folds 2``; see :mod:`torchmotion._cli._config`),
``--print_config`` prints the merged config.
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
    parser.add_argument("--quick", action="store_true",
                        help="reduced run, the config's quick block (configs/paper.yaml: 2 of the 8 folds, 4 "
                             "recordings each, no MHE; 46 s wall, 46 s CPU on a 2-core machine, against 9 min 11 s "
                             "wall, 9 min 10 s CPU for the full run)")
    parser.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)  # the test suite's smoke run
    parser.add_argument("--out", default=None,
                        help="output folder (default runs/<config name>; the committed reports are refreshed by "
                             "bash reports/make_reports.sh)")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress bar on stderr (it is drawn when stderr is a terminal; the log lines stay)")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument("--tuned", default=None, metavar="FILE",
                        help="a file written by `torchmotion export`: its tuned online settings (the noise parameters "
                             "and the settings they were tuned with) replace the config's online block; the models "
                             "are still learned per fold")


def default_out(name: str) -> Path:
    """Where a run writes without ``--out``: an untracked folder (``/runs/`` is in .gitignore)."""
    return Path("runs") / name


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


#: every config key is an option of evaluate
CONFIG_KEYS = None
CONFIG_EXAMPLE = "--online.q_deg 12 --evaluation.folds 2"


def base_config(args: argparse.Namespace) -> dict:
    """The config named by --config (with its quick block under --quick) and --tuned's online values."""
    from torchmotion.evaluation.config import load_config

    config = args.config
    if config == DEFAULT_CONFIG and not Path(config).is_file():
        config = None  # outside a checkout: the built-in defaults are configs/paper.yaml's settings
    mode = "tiny" if args.tiny else "quick" if args.quick else None
    cfg = load_config(config, mode=mode)
    if args.tuned:
        cfg["online"] = {**(cfg.get("online") or {}), **_tuned_online_values(args.tuned)}
        cfg["_tuned"] = str(Path(args.tuned).resolve())
    return cfg


def check_outputs(args: argparse.Namespace) -> None:
    from torchmotion._cli import check_output_folder

    if args.out is not None:
        check_output_folder(args.out)


def run(args: argparse.Namespace) -> int:
    from torchmotion._cli import check_output_folder
    from torchmotion._progress import Stopwatch, log
    from torchmotion.cli import CLIError
    from torchmotion.evaluation.config import ConfigError

    clock = Stopwatch()
    cfg = args.cfg
    # a given --out was checked by cli.py before the config was read (check_outputs); the default is checked here
    out = Path(args.out) if args.out else check_output_folder(str(default_out(cfg["name"])))

    from torchmotion.evaluation.experiments import run_experiments
    from torchmotion.evaluation.report import write_report

    try:
        state = run_experiments(cfg, progress=not args.no_progress)
    except (ConfigError, FileNotFoundError) as error:
        raise CLIError(str(error)) from None
    log.info("writing the report%s into %s", "" if args.no_figures else " and figures", out)
    summary = write_report(state, out, figures=False if args.no_figures else None)
    print(f"wrote {out / 'report.md'}, {out / 'results.json'}" +
          (f" and {len(summary['figures'])} figure{'s' if len(summary['figures']) > 1 else ''}"
           if summary["figures"] else "") +
          f" in {clock}", file=sys.stdout)
    return 0
