"""Tune the online pipeline's noise parameters on one fold: ``python train/tune.py fit --config configs/tune.yaml``.

A thin LightningCLI over :class:`torchmotion.training.TuningSystem` and :class:`torchmotion.training.FoldDataModule`.
Every run saves its ``config.yaml`` in the logger's folder, beside the ``checkpoints/`` folder the checkpoint
callback writes. ``python train/tune.py test --config ... --ckpt_path PATH`` scores a checkpoint on the held-out
subject; ``--print_config`` prints every setting with its default.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from lightning.pytorch.cli import LightningCLI  # noqa: E402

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
        parser.link_arguments("data.stride", "model.stride")


def main(args: list[str] | None = None, run: bool = True) -> TuneCLI:
    return TuneCLI(TuningSystem, FoldDataModule, args=args, run=run, seed_everything_default=0,
                   save_config_kwargs={"overwrite": True})


if __name__ == "__main__":
    main()
