"""``torchmotion fit``: format a config's demonstrations and learn a motion-model database (no optimiser).

The config is the evaluation's format (``configs/paper.yaml``; see :mod:`torchmotion.evaluation.config`); a
minimal one needs only ``dataset`` and ``models`` keys. Every subject's demonstrations are used unless
``--subjects`` names some (the fold protocol learns on the training subjects only). Every config key fit reads is
also an option (``--align.method linear``, ``--labels '[squat, stoop]'``); ``--print_config`` prints the merged
config.
"""

from __future__ import annotations

import argparse


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=None, help="YAML config (evaluation format); default: the embedded "
                        "paper-like dataset with the study's settings")
    parser.add_argument("--out", required=True, help="database file to write, e.g. checkpoints/paper_ppca.pt")
    parser.add_argument("--model", default=None, choices=["ppca", "promp"],
                        help="model kind (default: ppca if the config has it, else its only model)")
    parser.add_argument("--subjects", default=None, help="comma-separated subjects to learn from (default: all)")
    parser.add_argument("--max-demos", type=int, default=None,
                        help="at most this many demonstrations per motion (default: the config's "
                             "evaluation.max_train_demos)")


#: the config keys fit reads, each an option (``--align.method linear``, ``--models '{promp: {n_basis: 10}}'``)
CONFIG_KEYS = ("dataset", "joints", "labels", "models", "align")
CONFIG_EXAMPLE = "--align.method linear --labels '[squat]'"


def base_config(args: argparse.Namespace) -> dict:
    from torchmotion.evaluation.config import load_config

    return load_config(args.config)


def check_outputs(args: argparse.Namespace) -> None:
    from torchmotion._cli import check_output_file

    if args.out is not None:
        check_output_file(args.out)


def run(args: argparse.Namespace) -> int:
    from torchmotion._progress import Stopwatch, log
    from torchmotion.cli import CLIError
    from torchmotion.evaluation.config import resolve_root
    from torchmotion.training.learn import learn_database, load_dataset

    clock = Stopwatch()  # (--out was checked by cli.py before the config was read: check_outputs)
    try:
        cfg = args.cfg
        models = cfg["models"]
        kind = args.model or ("ppca" if "ppca" in models else next(iter(models)))
        if kind not in models:
            raise ValueError(f"{cfg['_path'] or 'config'}: models has no {kind!r} entry; present: {sorted(models)}")
        ds = cfg["dataset"]
        root = resolve_root(cfg)
        log.info("loading dataset %r", ds["name"])
        data = load_dataset(ds["name"], None if root is None else str(root), ds.get("options"), cfg.get("joints"))
        subjects = [s.strip() for s in args.subjects.split(",")] if args.subjects else None
        if subjects:
            unknown = sorted(set(subjects) - set(data.subjects))
            if unknown:
                raise ValueError(f"--subjects: {unknown} not in dataset {data.name!r}; subjects: {data.subjects}")
        log.info("learning %s models of %s from %d subject(s) of %r", kind, ", ".join(cfg["labels"]),
                 len(subjects or data.subjects), data.name)
        database = learn_database(data, cfg["labels"], subjects, kind, models[kind], cfg["align"]["method"],
                                  int(cfg["align"]["n_samples"]),
                                  args.max_demos or cfg["evaluation"].get("max_train_demos"))
        database.save(args.out)
    except (ValueError, FileNotFoundError, KeyError) as error:
        raise CLIError(str(error)) from None
    print(f"learned {kind} models {list(database.names)} from {len(subjects or data.subjects)} subject(s) of "
          f"{data.name!r} ({len(data.joint_names)} joints, {data.rate:g} Hz) in {clock} -> {args.out}")
    return 0
