"""Evaluation configs: YAML files of experiment settings, merged over defaults and checked.

A config names the dataset, the motions to recognise, the model settings and the evaluation's knobs; see
``configs/paper.yaml`` for every key with its meaning. Unknown keys are errors (a typo must not silently fall
back to a default). ``quick`` and ``tiny`` hold overrides applied by ``--quick`` / the test suite's tiny run.

Paths: a config path is taken relative to the current directory; a dataset ``root`` relative to the config
file's folder; when ``root`` is null, the environment variable ``TORCHMOTION_DATA`` (a folder holding the
datasets' folders) is tried, then ``../shared/data`` next to the working tree.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any

__all__ = ["DEFAULTS", "load_config", "merge", "resolve_root", "ConfigError"]


class ConfigError(ValueError):
    """A config file that cannot be used: names the file and the key."""


DEFAULTS: dict[str, Any] = {
    "name": "paper",
    "seed": 0,
    "dataset": {"name": "paper_like", "root": None, "folder": None, "options": {}},
    "joints": None,
    "labels": ["squat", "stoop"],
    "lift_labels": ["lift_knee", "lift_shoulder"],
    "cv": "subject",
    "models": {"ppca": {"n_latent": 5}, "promp": {"n_basis": 20}},
    "align": {"method": "linear", "n_samples": 100},
    "segmentation": None,
    "online": {},
    "evaluation": {
        "levels": [0.2, 0.5, 0.8],
        "onset_tolerance": 30,
        "failure_phase": 0.7,
        "folds": None,
        "max_recordings": None,
        "max_train_demos": None,
        "end_slack": 50,
        "iekf_runs": True,
        "mhe": True,
        "lifting": True,
        "baselines": ["nn_dtw", "hold_last", "model_mean", "oracle"],
        "figures": True,
        "dtw_downsample": 2,
        # other phase estimates (OnlineConfig.phase) run on the same streams and scored on the same levels, beside
        # the config's own (the report's "phase estimate" table); the config's own phase is skipped here
        "compare_phase": ["iekf_paper"],
    },
    # the forecast's bands calibrated per fold on an inner held-out subject (torchmotion.evaluation.calibration)
    "calibrate": {
        "enabled": False,
        "levels": None,  # the knots (progress) at which the bands are fitted; None = evaluation.levels
        "nominal": [0.5, 0.8, 0.95],  # the nominal levels whose coverage the fit matches
        "weights": [1.0, 1.0, 4.0],  # their weights in the fit's squared coverage error
        "growth": False,  # also fit a growth with the horizon (per second ahead); False: a scale per knot only
    },
    # the same reduced runs as configs/paper.yaml (used when that file is not at hand)
    "quick": {"evaluation": {"folds": 2, "max_recordings": 4, "mhe": False}},
    "tiny": {"evaluation": {"folds": 1, "max_recordings": 1, "max_train_demos": 8, "figures": False,
                            "lifting": False, "iekf_runs": False}},
}


def merge(base: dict, override: dict, where: str = "config") -> dict:
    """Deep-merge ``override`` into a copy of ``base``; keys absent from ``base`` are errors.

    Sub-dicts whose default is empty (``options``, ``online``, model kwargs) accept any keys: they are passed
    on to the dataset loader, ``OnlineConfig`` or the model constructor, which check them.
    """
    out = copy.deepcopy(base)
    for key, value in (override or {}).items():
        if key not in out and base:
            raise ConfigError(f"{where}: unknown key {key!r}; expected one of {sorted(base)}")
        if isinstance(value, dict) and isinstance(out.get(key), dict) and out[key]:
            out[key] = merge(out[key], value, f"{where}.{key}")
        else:
            out[key] = copy.deepcopy(value)
    return out


def load_config(path: str | os.PathLike | None = None, mode: str | None = None, **overrides: Any) -> dict:
    """Read a YAML config over :data:`DEFAULTS`.

    Args:
        path: YAML file (relative to the cwd); None gives the defaults (the embedded paper-like dataset).
        mode: None, ``"quick"`` or ``"tiny"``: apply that block's overrides (tiny implies quick first).
        overrides: top-level keys merged last (tests use this).

    Returns:
        The merged config dict, with ``_path`` (absolute file path or None) added.
    """
    import yaml

    raw: dict = {}
    if path is not None:
        path = Path(path).resolve()
        if not path.is_file():
            raise ConfigError(f"config file {path} not found")
        try:
            raw = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as error:
            raise ConfigError(f"config file {path} is not valid YAML: {error}") from None
        if not isinstance(raw, dict):
            raise ConfigError(f"config file {path}: expected a mapping at the top level, got {type(raw).__name__}")
    # the model set and the quick/tiny blocks are replaced, not merged: a config can ask for one model type
    # only, and its reduced runs do not inherit the paper's
    base = dict(DEFAULTS, **{k: {} for k in ("models", "quick", "tiny") if k in raw})
    cfg = merge(base, raw, str(path or "config"))
    if "models" in overrides:
        cfg["models"] = {}
    cfg = merge(cfg, overrides, "overrides")
    if mode not in (None, "quick", "tiny"):
        raise ConfigError(f"mode must be None, 'quick' or 'tiny', got {mode!r}")
    for step in (["quick"] if mode == "quick" else ["quick", "tiny"] if mode == "tiny" else []):
        block = cfg.get(step) or {}
        cfg = merge(cfg, {k: v for k, v in block.items()}, f"{path}:{step}")
    cfg["_path"] = str(path) if path is not None else None
    cfg["_mode"] = mode
    _check(cfg)
    return cfg


def _check(cfg: dict) -> None:
    where = cfg["_path"] or "config"
    if not cfg["labels"] or not all(isinstance(x, str) for x in cfg["labels"]):
        raise ConfigError(f"{where}: labels must be a non-empty list of motion labels, got {cfg['labels']!r}")
    if cfg["cv"] not in ("subject", "trial"):
        raise ConfigError(f"{where}: cv must be 'subject' or 'trial', got {cfg['cv']!r}")
    unknown = set(cfg["models"]) - {"ppca", "promp"}
    if unknown or not cfg["models"]:
        raise ConfigError(f"{where}: models must be among ppca, promp; got {sorted(cfg['models'])}")
    levels = cfg["evaluation"]["levels"]
    if not levels or not all(0.0 < float(x) < 1.0 for x in levels):
        raise ConfigError(f"{where}: evaluation.levels must lie in (0, 1), got {levels!r}")
    from torchmotion.online.config import PHASE_METHODS

    compare = cfg["evaluation"]["compare_phase"] or []
    if not isinstance(compare, list) or set(compare) - set(PHASE_METHODS):
        raise ConfigError(f"{where}: evaluation.compare_phase must be a list among {list(PHASE_METHODS)}, got "
                          f"{compare!r}")
    _check_calibrate(cfg["calibrate"], where)
    known = {"nn_dtw", "hold_last", "model_mean", "oracle"}
    bad = set(cfg["evaluation"]["baselines"]) - known
    if bad:
        raise ConfigError(f"{where}: unknown baselines {sorted(bad)}; known: {sorted(known)}")


def _numbers(value) -> bool:
    import math

    return isinstance(value, list) and bool(value) and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(float(x)) for x in value)


def _check_calibrate(c: dict, where: str) -> None:
    """The ``calibrate:`` block: each bad field named with what it must be."""
    if not isinstance(c, dict):
        raise ConfigError(f"{where}: calibrate must be a mapping, got {c!r}")
    for name in ("enabled", "growth"):
        if not isinstance(c[name], bool):
            raise ConfigError(f"{where}: calibrate.{name} must be true or false, got {c[name]!r}")
    levels = c["levels"]
    if levels is not None and (not _numbers(levels) or not all(0.0 < float(x) < 1.0 for x in levels)
                               or any(b <= a for a, b in zip(levels, levels[1:]))):
        raise ConfigError(f"{where}: calibrate.levels must be null or strictly increasing progress values in (0, 1), "
                          f"got {levels!r}")
    if not _numbers(c["nominal"]) or not all(0.0 < float(x) < 1.0 for x in c["nominal"]):
        raise ConfigError(f"{where}: calibrate.nominal must be a non-empty list of band levels in (0, 1), got "
                          f"{c['nominal']!r}")
    w = c["weights"]
    if not _numbers(w) or len(w) != len(c["nominal"]) or any(float(x) < 0 for x in w) or not any(float(x) > 0 for x in w):
        raise ConfigError(f"{where}: calibrate.weights must be {len(c['nominal'])} numbers >= 0 (one per "
                          f"calibrate.nominal level), not all 0, got {w!r}")


def resolve_root(cfg: dict) -> Path | None:
    """The dataset's root folder: config ``dataset.root`` (relative to the config file), else
    ``$TORCHMOTION_DATA/<dataset.folder>``, else ``../shared/data/<dataset.folder>`` beside the cwd's checkout;
    None when the dataset needs no files (paper_like) or none of these exists (shipped subsets)."""
    ds = cfg["dataset"]
    if ds.get("root"):
        root = Path(os.path.expanduser(str(ds["root"])))
        if not root.is_absolute() and cfg.get("_path"):
            root = Path(cfg["_path"]).parent / root
        return root.resolve()
    folder = ds.get("folder")
    if not folder:
        return None
    candidates = []
    if os.environ.get("TORCHMOTION_DATA"):
        candidates.append(Path(os.environ["TORCHMOTION_DATA"]) / folder)
    here = Path.cwd()
    candidates += [here.parent / "shared" / "data" / folder, here / "data" / folder]
    for c in candidates:
        if c.is_dir():
            return c.resolve()
    return None
