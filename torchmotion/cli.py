"""The ``torchmotion`` command.

Each subcommand lives in its own module under :mod:`torchmotion._cli` and exposes two functions:
``configure(parser)`` adds its arguments, ``run(args) -> int`` does the work. The modules are imported
lazily, so ``torchmotion --version`` and ``torchmotion --help`` stay fast and a broken optional
dependency of one subcommand never breaks the others.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from torchmotion import __version__

#: subcommand name -> (module under torchmotion._cli, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "datasets": ("datasets", "list the datasets torchmotion knows, where their files are expected, and whether present"),
    "fit": ("fit", "format the demonstrations of a config's dataset and learn a motion-model database"),
    "predict": ("predict", "run the online predictor over a recording and write per-sample outputs"),
    "evaluate": ("evaluate", "the paper's experiments with inter-subject cross-validation, with baselines"),
    "export": ("export", "export a tuned checkpoint as a portable database or a TorchScript streaming step"),
}


class CLIError(Exception):
    """An error meant for the user of the command line: printed without a traceback."""


def _available() -> dict[str, tuple[str, str]]:
    found = {}
    for name, (module, help_text) in SUBCOMMANDS.items():
        if importlib.util.find_spec(f"torchmotion._cli.{module}") is not None:
            found[name] = (module, help_text)
    return found


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="torchmotion",
        description="Recognise and predict ongoing human motions with probabilistic motion models.",
        allow_abbrev=False,  # --out must not be reached by --o, nor a typo by its prefix
    )
    parser.add_argument("--version", action="version", version=f"torchmotion {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in _available().items():
        sub_parser = sub.add_parser(name, help=help_text, description=help_text, allow_abbrev=False)
        sub_parser.set_defaults(_module=module)
        importlib.import_module(f"torchmotion._cli.{module}").configure(sub_parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    module = importlib.import_module(f"torchmotion._cli.{args._module}")
    from torchmotion._progress import log_to_stderr, show_progress

    log_to_stderr()  # what each stage is doing, on stderr; stdout keeps the one-line summary
    show_progress(False if getattr(args, "no_progress", False) else None)
    try:
        return int(module.run(args) or 0)
    except CLIError as error:
        print(f"torchmotion {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
