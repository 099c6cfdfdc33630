"""The ``torchmotion`` command.

Each subcommand lives in its own module under :mod:`torchmotion._cli` and exposes two functions:
``configure(parser)`` adds its arguments, ``run(args) -> int`` does the work. The modules are imported
lazily, so ``torchmotion --version`` and ``torchmotion --help`` stay fast and a broken optional
dependency of one subcommand never breaks the others.

A subcommand that reads a config (fit, evaluate, predict) also has ``CONFIG_KEYS`` (the config keys it
takes; None: all), ``check_outputs(args)`` (its output paths, checked first) and ``base_config(args)`` (the
config its own options name, before the command line's overrides): every key then is a dotted option, ``--online.q_deg 12``, parsed by jsonargparse as in
``train/tune.py`` (see :mod:`torchmotion._cli._config`). No parser accepts abbreviated options.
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
    "calibrate": ("calibrate", "fit the forecast's bands on a held-out subject through the predictor (online values)"),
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


def _parse_config_command(name: str, module, argv: list[str]) -> argparse.Namespace | None:
    """Parse a subcommand with config options (``module.CONFIG_KEYS``) in two passes.

    The first pass reads only the subcommand's own options (``--config``, ``--quick``, ``--checkpoint``...) to
    build the base config (``module.base_config``); the second is a jsonargparse parser of the own options and
    every config key as a dotted option defaulting to the base config's value, so ``--help`` shows the values
    that will be used, unknown options and wrong types are errors, and ``--print_config`` prints the result.
    Returns None after ``--print_config``.
    """
    from jsonargparse import ArgumentParser

    from torchmotion._cli import _config
    from torchmotion.evaluation.config import ConfigError, _check

    keys = module.CONFIG_KEYS
    first = argparse.ArgumentParser(prog=f"torchmotion {name}", add_help=False, allow_abbrev=False)
    module.configure(first)
    for action in first._actions:
        action.required = False  # checked by the second pass, which also answers --help
    known, _ = first.parse_known_args(argv)
    if hasattr(module, "check_outputs"):
        module.check_outputs(known)  # a bad --out fails at once, before any config or data is read
    try:
        base = module.base_config(known)
        values = _config.effective(base, keys)
    except (ConfigError, ValueError, FileNotFoundError, OSError) as error:
        raise CLIError(str(error)) from None
    help_text = SUBCOMMANDS[name][1]
    parser = ArgumentParser(
        prog=f"torchmotion {name}", allow_abbrev=False,
        description=f"{help_text}. Every config key is an option (the syntax of train/tune.py), e.g. "
                    f"{module.CONFIG_EXAMPLE}; the defaults shown are the merged config's (--config file "
                    "included); --print_config prints it as YAML.")
    module.configure(parser)
    _config.add_arguments(parser, values, keys)
    if any(a == "--print_config" or a.startswith("--print_config=") for a in argv):
        for action in parser._actions:
            action.required = False  # printing the config needs no --out, --checkpoint...
    namespace = parser.parse_args(argv)
    if "print_config" in namespace:
        print(_config.dump(namespace, keys), end="")
        return None
    cfg = _config.apply(base, namespace, keys)
    try:
        if keys is None or "labels" in keys:
            _check(cfg)
        from torchmotion.online import OnlineConfig

        OnlineConfig(**cfg.get("online", {}))  # its own checks (onset, phase, onset_rows...)
    except (ConfigError, ValueError) as error:
        raise CLIError(str(error)) from None
    args = _config.own_namespace(namespace, keys)
    args.cfg, args.command, args._module = cfg, name, SUBCOMMANDS[name][0]
    return args


def parse_args(argv: list[str] | None = None) -> argparse.Namespace | None:
    """The parsed command line: ``args.command`` (None: no subcommand), the subcommand's options and, for the
    subcommands with a config (fit, evaluate, predict), ``args.cfg``, the merged config. None after
    ``--print_config``.

    Raises:
        CLIError: a config that cannot be used (file, key, expectation in the message).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    available = _available()
    if argv and argv[0] in available:
        module = importlib.import_module(f"torchmotion._cli.{available[argv[0]][0]}")
        if hasattr(module, "CONFIG_KEYS"):
            return _parse_config_command(argv[0], module, argv[1:])
    return build_parser().parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    try:
        args = parse_args(argv)
    except CLIError as error:
        command = (list(sys.argv[1:] if argv is None else argv) or [""])[0]
        print(f"torchmotion {command}: error: {error}", file=sys.stderr)
        return 2
    if args is None:
        return 0
    if args.command is None:
        build_parser().print_help()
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
    # through the module, not this __main__ copy: the subcommands raise torchmotion.cli.CLIError
    from torchmotion.cli import main as _main

    sys.exit(_main())
