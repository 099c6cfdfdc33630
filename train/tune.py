"""Tune the online pipeline's noise parameters on one fold: ``python train/tune.py fit --config configs/tune.yaml``.

A thin LightningCLI over :class:`torchmotion.training.TuningSystem` and :class:`torchmotion.training.FoldDataModule`.
Every run saves its ``config.yaml`` in the logger's folder, beside the ``checkpoints/`` folder the checkpoint
callback writes. ``python train/tune.py test --config ... --ckpt_path PATH`` scores a checkpoint on the held-out
subject; ``--print_config`` prints every setting with its default.
"""

from __future__ import annotations

import re
import sys
from argparse import ArgumentError
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from lightning.pytorch.cli import LightningCLI  # noqa: E402

from torchmotion._progress import Stopwatch, log_to_stderr  # noqa: E402
from torchmotion.training.checkpoint import read_checkpoint  # noqa: E402
from torchmotion.training.datamodule import FoldDataModule  # noqa: E402
from torchmotion.training.system import TuningSystem  # noqa: E402


class TuneCLI(LightningCLI):
    """Every checkpoint it reads loads with ``weights_only=True``: ``--ckpt_path`` is checked here first (a
    :class:`~torchmotion.training.CheckpointError` naming the file), and the system makes its trainer's checkpoint
    IO weights-only (:mod:`torchmotion.training.safe_io`), whatever ``TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD`` says."""

    def parse_arguments(self, parser, args) -> None:
        super().parse_arguments(parser, args)
        subcommand = self.config.get("subcommand")
        ckpt_path = self.config[subcommand].get("ckpt_path") if subcommand else None
        if ckpt_path:
            read_checkpoint(ckpt_path)

    def add_arguments_to_parser(self, parser) -> None:
        # The progress levels are given once, in data; the system reports the same ones.
        parser.link_arguments("data.levels", "model.levels")


def _explain(message: str, args: list[str]) -> str:
    """jsonargparse's message, with the config file that holds an unknown key (it names the key only)."""
    match = re.search(r"(?:Group '([\w.]+)'|Subcommand '\w+') does not accept option '([\w.]+)'", message)
    if not match:
        return message
    key = ".".join(part for part in match.groups() if part)
    files = [value for flag, value in zip(args, args[1:]) if flag in ("--config", "-c")]
    files += [a.split("=", 1)[1] for a in args if a.startswith("--config=")]
    for name in files:
        try:
            tree = yaml.safe_load(Path(name).read_text())
            for part in key.split("."):
                tree = tree[part]
        except (OSError, yaml.YAMLError, KeyError, TypeError):
            continue
        return f"{name}: unknown key {key} ({message})"
    return message


def main(args: list[str] | None = None, run: bool = True) -> TuneCLI:
    log_to_stderr()  # the data module's set-up (alignment, model fitting) says what it is doing
    clock = Stopwatch()
    # allow_abbrev=False: a misspelt or shortened option (--data.fol 1) is an error, not silently --data.fold;
    # exit_on_error=False: the error comes here, to be told with the config file that holds a bad key
    try:
        cli = TuneCLI(TuningSystem, FoldDataModule, args=args, run=run, seed_everything_default=0,
                      save_config_kwargs={"overwrite": True},
                      parser_kwargs={"allow_abbrev": False, "exit_on_error": False})
    except ArgumentError as error:
        print(f"tune.py: error: {_explain(str(error), list(sys.argv[1:] if args is None else args))}\n"
              "(every option with its default: python train/tune.py fit --help)", file=sys.stderr)
        raise SystemExit(2) from None
    if run:
        where = cli.trainer.log_dir or "."
        print(f"{cli.subcommand} done in {clock}: logs, config.yaml and checkpoints in {where}")
    return cli


if __name__ == "__main__":
    main()
