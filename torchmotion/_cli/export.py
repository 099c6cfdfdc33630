"""``torchmotion export``: a tuning checkpoint as a portable database file, or the streaming step as TorchScript.

``--format database`` (default) writes the fold's database with the tuned noise values (``torchmotion evaluate``
and ``predict`` read it like any database file); ``--format torchscript`` writes the MotionPredictor's streaming
step as a TorchScript module that runs with torch alone (e.g. from C++ through libtorch).
"""

from __future__ import annotations

import argparse


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, help="Lightning checkpoint of a tuning run (train/tune.py), "
                        "or, for torchscript, also a database file")
    parser.add_argument("--format", default="database", choices=["database", "torchscript"])
    parser.add_argument("--out", required=True, help="file to write")
    parser.add_argument("--batch-size", type=int, default=1, help="torchscript: streams per step (fixed)")


def run(args: argparse.Namespace) -> int:
    from torchmotion._cli import check_output_file
    from torchmotion.cli import CLIError
    from torchmotion.training.checkpoint import CheckpointError

    check_output_file(args.out)
    try:
        if args.format == "database":
            from torchmotion.training.export import export_database

            path = export_database(args.checkpoint, args.out)
            print(f"exported the tuned database of {args.checkpoint} -> {path}")
        else:
            from torchmotion.training.scripted import export_torchscript

            path = export_torchscript(args.checkpoint, args.out, batch_size=args.batch_size)
            print(f"exported the TorchScript streaming step of {args.checkpoint} -> {path}")
    except (CheckpointError, ValueError, FileNotFoundError) as error:
        raise CLIError(str(error)) from None
    return 0
