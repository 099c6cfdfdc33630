"""The fold protocol of the tuning report: learn on training subjects, tune on others, score on the held-out one.

For each fold: the data module learns the database on the training subjects; the study's hand-set values and the
tuned ones (the checkpoint with the lowest validation loss on the *tuning* subject) are both scored on the
held-out subject's demonstrations at 20/50/80 % (intent accuracy, prediction RMSE, log predictive density); the
TensorBoard curves of each run are exported as PNG from the event files.

    python -m torchmotion.training.protocol --folds 0 1 2 3 --epochs 12 --out reports/tune
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from torchmotion.training.scoring import level_name, score_pairs

__all__ = ["run_fold", "pool", "write_report", "main"]

# exported from the event files
CURVES = ["train/loss", "train/nlpd", "train/cross_entropy", "val/nlpd", "val/intent_accuracy", "val/rmse",
          "param/conditioning_noise", "param/initial_variance", "param/observation_noise_scale",
          "param/belief_obs_weight", "val/loss"]


def _hand_values(online: dict | None = None) -> dict[str, float]:
    """The hand-set values (the config's, before tuning) as OnlineConfig fields."""
    from torchmotion.online import OnlineConfig
    from torchmotion.online.params import PARAMETER_NAMES

    config = OnlineConfig(**(online or {}))
    return {n: float(getattr(config, n)) for n in PARAMETER_NAMES}


def _predictor(database, online: dict | None, values: dict[str, float]):
    from torchmotion.online import MotionPredictor, OnlineConfig

    return MotionPredictor(database.double(), OnlineConfig(**{**(online or {}), **values}), dtype=torch.float64)


def _record_class():
    from lightning.pytorch.callbacks import Callback

    class RecordValidation(Callback):
        """Noise values and validation scores at the end of every validation epoch."""

        def __init__(self) -> None:
            self.epochs: list[dict] = []

        def on_validation_end(self, trainer, pl_module) -> None:  # after the module logged its epoch metrics
            metrics = {k[4:]: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("val/")}
            self.epochs.append({"epoch": trainer.current_epoch, "step": trainer.global_step, "val": metrics,
                                "noise": pl_module.tuned_values()})

    return RecordValidation


def _RecordValidation():
    return _record_class()()


def select_epoch(epochs: list[dict], hand_val: dict, keep_rmse: bool = False, hand: dict | None = None) -> dict:
    """The epoch with the lowest validation NLPD among those whose validation intent accuracy (on the tuning
    subject) is not below the hand-set values' (and, with ``keep_rmse``, whose validation RMSE is not above
    theirs); the hand-set values themselves when no epoch qualifies.

    Selection sees only the tuning subject, never the held-out one. ``hand``: the hand-set values (OnlineConfig
    fields; default: the config defaults').
    """
    # 1e-6: logged metrics are float32, the hand-set scores float64
    ok = [e for e in epochs if e["val"].get("intent_accuracy", -1.0) >= hand_val["intent_accuracy"] - 1e-6
          and e["val"].get("nlpd", float("inf")) < hand_val["nlpd"]
          and (not keep_rmse or e["val"].get("rmse", float("inf")) <= hand_val["rmse"] * (1 + 1e-6))]
    if not ok:
        return {"epoch": -1, "val": hand_val, "noise": hand if hand is not None else _hand_values()}
    return min(ok, key=lambda e: e["val"]["nlpd"])


def run_fold(fold: int, out_dir: Path, epochs: int = 12, data: dict | None = None, model: dict | None = None,
             trainer: dict | None = None) -> dict:
    """Tune one fold and score hand-set vs tuned values on its held-out subject (see the module docstring)."""
    import lightning.pytorch as L
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.loggers import TensorBoardLogger

    from torchmotion.training.datamodule import FoldDataModule
    from torchmotion.training.figures import plot_scalars, read_scalars
    from torchmotion.training.system import TuningSystem

    L.seed_everything(fold, verbose=False)
    dm = FoldDataModule(fold=fold, **(data or {}))
    start = time.perf_counter()
    dm.setup("fit")
    learn_s = time.perf_counter() - start
    levels = tuple(dm.hparams.levels)
    system = TuningSystem(levels=levels, **(model or {}))
    system.set_database(dm.database)
    online = system.hparams.online
    hand_values = _hand_values(online)
    options = {"start": system.hparams.start, "max_future": system.hparams.max_future, "eps": system.hparams.eps}
    hand_predictor = _predictor(dm.database, online, hand_values)
    hand = score_pairs(hand_predictor, dm.test_dataloader(), levels, **options)
    hand_val = score_pairs(hand_predictor, dm.val_dataloader(), levels, **options)

    logger = TensorBoardLogger(str(out_dir / "runs"), name=f"fold{fold}")
    ckpt = ModelCheckpoint(filename="{epoch}", save_top_k=-1, save_last=True)
    record = _RecordValidation()
    run = L.Trainer(max_epochs=epochs, logger=logger, callbacks=[ckpt, record], enable_progress_bar=False,
                    enable_model_summary=False, log_every_n_steps=1, num_sanity_val_steps=0, **(trainer or {}))
    start = time.perf_counter()
    run.fit(system, dm)
    tune_s = time.perf_counter() - start
    chosen = select_epoch(record.epochs, hand_val, hand=hand_values)
    values = chosen["noise"]
    tuned = score_pairs(_predictor(dm.database, online, values), dm.test_dataloader(), levels, **options)
    logger.experiment.flush()
    curves = out_dir / f"curves_fold{fold}.png"
    plot_scalars(read_scalars(logger.log_dir), CURVES, curves,
                 title=f"fold {fold}: held out {dm.split.test}, tuned on {', '.join(dm.split.tune)}")
    return {"fold": fold, "test": dm.split.test, "tune": list(dm.split.tune), "train": list(dm.split.train),
            "models": list(dm.database.names), "hand": hand, "tuned": tuned, "tuned_values": values,
            "hand_val": hand_val, "chosen_epoch": chosen["epoch"], "chosen_val": chosen["val"],
            "epochs": record.epochs, "checkpoint_dir": str(ckpt.dirpath), "log_dir": logger.log_dir,
            "curves": curves.name, "learn_seconds": learn_s, "tune_seconds": tune_s}


def rescore(out_dirs: list[Path], suffix: str = "_keep_rmse") -> list[Path]:
    """Re-select every fold's epoch with ``keep_rmse=True`` in existing reports and score the new choice and the
    hand-set values on the held-out subject (each fold's database is learned once for all reports; everything is
    recomputed with the current code). Writes ``<out_dir><suffix>/``."""
    import shutil

    from torchmotion.training.datamodule import FoldDataModule
    from torchmotion.training.system import TuningSystem

    reports = [json.loads((d / "results.json").read_text()) for d in out_dirs]
    new = [[] for _ in reports]
    for k, first in enumerate(reports[0]["folds"]):
        settings = reports[0]["settings"]
        data = {key: settings[key] for key in ("labels", "model", "align", "model_options", "n_tune",
                                               "batch_size") if key in settings}
        dm = FoldDataModule(fold=first["fold"], **data)
        dm.setup("fit")
        online = settings.get("online")
        # both value sets scored again, with this code, on the same pairs
        hand = score_pairs(_predictor(dm.database, online, _hand_values(online)), dm.test_dataloader(),
                           dm.hparams.levels)
        for i, report in enumerate(reports):
            r = dict(report["folds"][k])
            r["hand"] = hand
            chosen = select_epoch(r["epochs"], r["hand_val"], keep_rmse=True)
            r["tuned"] = score_pairs(_predictor(dm.database, online, chosen["noise"]), dm.test_dataloader(),
                                     dm.hparams.levels)
            r["tuned_values"], r["chosen_epoch"], r["chosen_val"] = chosen["noise"], chosen["epoch"], chosen["val"]
            new[i].append(r)
    paths = []
    for d, report, results in zip(out_dirs, reports, new):
        target = Path(str(d) + suffix)
        target.mkdir(parents=True, exist_ok=True)
        for png in d.glob("curves_fold*.png"):
            shutil.copy(png, target / png.name)
        settings = dict(report["settings"], selection="keep_rmse", argv=report["settings"]["argv"] + " (then --rescore)")
        paths.append(write_report(results, target, settings))
    return paths


def pool(results: list[dict], which: str, levels=(0.2, 0.5, 0.8)) -> dict[str, float]:
    """Count-weighted means over folds of ``which`` (``"hand"`` or ``"tuned"``) scores."""
    out = {}
    for suffix in [""] + [f"_{level_name(x)}" for x in levels]:
        n = sum(r[which].get(f"count{suffix}", 0.0) for r in results)
        for key in ("intent_accuracy", "rmse", "lpd", "nlpd"):
            out[f"{key}{suffix}"] = sum(r[which][f"{key}{suffix}"] * r[which][f"count{suffix}"] for r in results) / n
        out[f"count{suffix}"] = n
    return out


def write_report(results: list[dict], out_dir: Path, settings: dict) -> Path:
    """``README.md`` (tables) and ``results.json`` under ``out_dir``."""
    levels = settings.get("levels", (0.2, 0.5, 0.8))
    hand, tuned = pool(results, "hand", levels), pool(results, "tuned", levels)
    lines = ["# Tuned vs hand-set noise parameters, on held-out subjects", "",
             "Generated by `python -m torchmotion.training.protocol " + settings["argv"] + "`.", "",
             "Per fold: models learned on the training subjects, noise tuned on the tuning subject, the epoch chosen "
             "on that subject alone (lowest validation NLPD among epochs whose validation intent accuracy is not below "
             "the hand-set values'; the hand-set values if none), both value sets scored on the held-out subject, "
             "never seen by either. Pairs: every squat/stoop demonstration of the held-out subject cut at 20/50/80 % (prefix "
             "observed from the labelled onset). LPD = mean log predictive density of the true future per sample and "
             "joint under the posterior mixture of conditioned models (nats, higher is better); RMSE of the selected "
             "model's conditioned mean (degrees); intent accuracy = argmax posterior is the true motion.", "",
             f"Settings: {json.dumps({k: v for k, v in settings.items() if k != 'argv'})}", "",
             f"## Pooled over {len(results)} fold(s) ({int(hand['count'])} pairs)", "",
             "| progress | intent acc. hand | intent acc. tuned | RMSE hand | RMSE tuned | LPD hand | LPD tuned |",
             "|---|---|---|---|---|---|---|"]
    for suffix, label in [(f"_{level_name(x)}", f"{level_name(x)} %") for x in levels] + [("", "all")]:
        lines.append(f"| {label} | {hand['intent_accuracy' + suffix]:.3f} | {tuned['intent_accuracy' + suffix]:.3f} | "
                     f"{hand['rmse' + suffix]:.2f} | {tuned['rmse' + suffix]:.2f} | {hand['lpd' + suffix]:.3f} | "
                     f"{tuned['lpd' + suffix]:.3f} |")
    lines += ["", "## Per fold", "",
              "| fold | held out | tuned on | intent acc. hand -> tuned | RMSE hand -> tuned | LPD hand -> tuned | "
              "tuned values | curves |", "|---|---|---|---|---|---|---|---|"]
    tuned_names = settings.get("tune") or []
    for r in results:
        v = ", ".join(f"{n} {r['tuned_values'][n]:.3g}" for n in tuned_names if n in r["tuned_values"])
        lines.append(f"| {r['fold']} | {r['test']} | {', '.join(r['tune'])} | {r['hand']['intent_accuracy']:.3f} -> "
                     f"{r['tuned']['intent_accuracy']:.3f} | {r['hand']['rmse']:.2f} -> {r['tuned']['rmse']:.2f} | "
                     f"{r['hand']['lpd']:.3f} -> {r['tuned']['lpd']:.3f} | {v} | "
                     f"[png]({r['curves']}) (epoch {r['chosen_epoch']}) |")
    h = _hand_values(settings.get("online"))
    lines += ["", "Hand-set (the config's, OnlineConfig fields; process_noise per sample): "
              + ", ".join(f"{k} {v:g}" for k, v in h.items()) + ".", ""]
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(json.dumps({"settings": settings, "pooled": {"hand": hand, "tuned": tuned},
                                                      "folds": results}, indent=1))
    path = out_dir / "README.md"
    path.write_text("\n".join(lines))
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    parser.add_argument("--folds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--epochs", type=int, default=12)
    parser.add_argument("--out", default="reports/tune")
    parser.add_argument("--model", default="ppca", choices=["ppca", "promp"])
    parser.add_argument("--align", default="linear")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--lr", type=float, default=0.15)
    parser.add_argument("--cross-entropy-weight", type=float, default=1.0)
    parser.add_argument("--tune", nargs="+", default=["conditioning_noise", "initial_variance",
                                                      "observation_noise_scale", "belief_obs_weight"])
    parser.add_argument("--n-tune", type=int, default=1, help="tuning subjects per fold")
    parser.add_argument("--onset", default="labelled", choices=["labelled", "soft_dtw"])
    parser.add_argument("--lead-in", type=int, default=60, help="samples before each onset (soft_dtw onset)")
    parser.add_argument("--max-pairs", type=int, default=0, help="at most this many pairs per split (0: all)")
    parser.add_argument("--rescore", nargs="+", default=None, metavar="REPORT_DIR",
                        help="re-select epochs that also keep the validation RMSE, rescore, write <dir>_keep_rmse")
    parser.add_argument("--replot", action="store_true", help="only redraw the curves of an existing report from "
                        "its event files")
    args = parser.parse_args(argv)
    out_dir = Path(args.out)
    if not (args.rescore or args.replot):
        from torchmotion._cli import check_output_folder
        from torchmotion.cli import CLIError

        try:
            check_output_folder(args.out)  # before hours of tuning, not after them
        except CLIError as error:
            parser.error(str(error))
    if args.rescore:
        for path in rescore([Path(p) for p in args.rescore]):
            print(f"report: {path}")
        return 0
    if args.replot:
        from torchmotion.training.figures import plot_scalars, read_scalars

        for r in json.loads((out_dir / "results.json").read_text())["folds"]:
            plot_scalars(read_scalars(r["log_dir"]), CURVES, out_dir / r["curves"],
                         title=f"fold {r['fold']}: held out {r['test']}, tuned on {', '.join(r['tune'])}")
        return 0
    data = {"labels": ["squat", "stoop"], "model": args.model, "align": args.align, "max_pairs": args.max_pairs,
            "model_options": {"n_latent": 5} if args.model == "ppca" else {"n_basis": 20}}
    data["n_tune"] = args.n_tune
    data["batch_size"] = args.batch_size
    model = {"lr": args.lr, "cross_entropy_weight": args.cross_entropy_weight, "figures": True, "tune": args.tune}
    if args.onset == "soft_dtw":  # from the lead-in on: the predictor's soft-DTW onset starts the motion
        data["lead_in"] = args.lead_in
        model.update(start="stream", online={"onset": "soft_dtw"})
    results = []
    for fold in args.folds:
        results.append(run_fold(fold, out_dir, args.epochs, data, model))
        print(json.dumps({k: results[-1][k] for k in ("fold", "test", "tuned_values")}), flush=True)
        settings = {"argv": " ".join(argv if argv is not None else __import__("sys").argv[1:]), "epochs": args.epochs,
                    **data, **model, "levels": [0.2, 0.5, 0.8], "torch": torch.__version__}
        write_report(results, out_dir, settings)  # after every fold, so a cut-short run still reports
    print(f"report: {out_dir / 'README.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
