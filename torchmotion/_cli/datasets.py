"""``torchmotion datasets``: the datasets torchmotion knows, where their files are expected, whether present.

``torchmotion datasets`` prints one line per dataset; ``torchmotion datasets NAME`` loads that dataset and
prints its subjects, labels and demonstration counts.
"""

from __future__ import annotations

import argparse
import json


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", nargs="?", default=None, help="load this dataset and describe it (default: list all)")
    parser.add_argument(
        "--root", default=None, help="data root holding the dataset folders (default: $TORCHMOTION_DATA or ../shared/data)"
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")


def _cell(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return str(value)


def _table(rows: list[dict]) -> str:
    columns = [("name", "dataset"), ("present", "present"), ("recordings", "recordings"),
               ("demonstrations", "demos"), ("expected", "expected at")]
    cells = [[header for _, header in columns]] + [[_cell(row[key]) for key, _ in columns] for row in rows]
    widths = [max(len(line[k]) for line in cells) for k in range(len(columns))]
    lines = ["  ".join(text.ljust(width) for text, width in zip(line, widths)).rstrip() for line in cells]
    lines.insert(1, "  ".join("-" * width for width in widths))
    notes = [f"  {row['name']}: {row['description']}" for row in rows]
    return "\n".join(lines + ["", *notes])


def run(args: argparse.Namespace) -> int:
    from torchmotion.cli import CLIError
    from torchmotion.data import DataFormatError, UnknownDatasetError
    from torchmotion.datasets import info, load

    try:
        rows = info(args.name, root=args.root)
    except UnknownDatasetError as error:
        raise CLIError(str(error)) from None
    if args.name is None:
        print(json.dumps(rows, indent=2) if args.json else _table(rows))
        return 0
    try:
        data = load(args.name, root=args.root)
    except DataFormatError as error:  # includes a missing folder
        raise CLIError(str(error)) from None
    detail = {
        **rows[0],
        "recordings": len(data),
        "demonstrations": sum(len(r.segments) for r in data.recordings),
        "subjects": data.subjects,
        "joints": list(data.joint_names),
        "rate": data.rate,
        "counts": data.counts(),
    }
    if args.json:
        print(json.dumps(detail, indent=2))
    else:
        for key, value in detail.items():
            print(f"{key:15s} {_cell(value)}")
    return 0
