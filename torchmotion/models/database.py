"""The motion-model database: named trajectory models with prior probabilities, and its portable file.

File format (``torch.save`` of plain containers, read back with ``torch.load(weights_only=True)``, no Lightning)::

    {"format": "torchmotion.MotionDatabase", "format_version": 1, "torchmotion_version": "...",
     "names": [str], "log_prior": Tensor (M,), "joint_names": [str], "rate": float, "durations": [float],
     "models": [{"class": "PPCA" | "ProMP", "config": {constructor args}, "fit_options": {...},
                 "joint_names": [str], "rate": float, "state": {buffer name: Tensor}}]}

``T_nom`` of each model is its ``duration`` buffer (also listed under ``durations`` for readers of the file).
Files are written atomically (temporary file in the same folder, then ``os.replace``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from torch import nn

from torchmotion._atomic import atomic_open
from torchmotion.models.base import TrajectoryModel
from torchmotion.models.ppca import PPCA
from torchmotion.models.promp import ProMP
from torchmotion.models.stacked import StackedModels

__all__ = ["MotionDatabase", "DatabaseFormatError", "MODELS", "FORMAT_VERSION"]

#: Model names accepted by :meth:`MotionDatabase.from_aligned` (and YAML configs).
MODELS: dict[str, type[TrajectoryModel]] = {"ppca": PPCA, "promp": ProMP}
_BY_CLASS = {cls.__name__: cls for cls in MODELS.values()}
FORMAT = "torchmotion.MotionDatabase"
FORMAT_VERSION = 1
_FIT_KEYS = ("method",)


class DatabaseFormatError(ValueError):
    """A database file is unreadable, truncated, foreign or of an unsupported format version."""


class MotionDatabase(nn.Module):
    """Named motion models with prior probabilities ``p(a)`` (paper III-D).

    Args:
        models: ``{name: fitted model}`` (order kept) or a sequence of ``(name, model)``.
        log_prior: ``(M,)`` log prior probabilities (normalised here); uniform by default.

    >>> from torchmotion.models import PPCA
    >>> demos = torch.randn(8, 20, 2, dtype=torch.float64).cumsum(1)
    >>> data = {"squat": (demos, torch.full((8,), 2.0)), "stoop": (demos + 1, torch.full((8,), 1.5))}
    >>> db = MotionDatabase.from_aligned(data, model="ppca", joint_names=("hip", "knee"), rate=100.0, n_latent=2)
    >>> db.names, tuple(db.stacked().mean(torch.rand(3, 2, 5, dtype=torch.float64)).shape)
    (['squat', 'stoop'], (3, 2, 5, 2))
    """

    def __init__(self, models: Mapping[str, TrajectoryModel] | Sequence[tuple[str, TrajectoryModel]],
                 log_prior: torch.Tensor | None = None) -> None:
        super().__init__()
        items = list(models.items()) if isinstance(models, Mapping) else list(models)
        if not items:
            raise ValueError("MotionDatabase: no models given")
        self.names = [str(name) for name, _ in items]
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"MotionDatabase: duplicate model names {self.names}")
        self.models = nn.ModuleList([model for _, model in items])
        first = self.models[0]
        for name, model in items:
            if not isinstance(model, TrajectoryModel):
                raise ValueError(f"MotionDatabase: {name!r} is a {type(model).__name__}, not a TrajectoryModel")
            model._require_fitted()
            if tuple(model.joint_names) != tuple(first.joint_names):
                raise ValueError(f"MotionDatabase: {name!r} has joints {list(model.joint_names)}, "
                                 f"{self.names[0]!r} has {list(first.joint_names)}")
            if abs(model.rate - first.rate) > 1e-9 * max(1.0, first.rate):
                raise ValueError(f"MotionDatabase: {name!r} was learned at {model.rate} Hz, "
                                 f"{self.names[0]!r} at {first.rate} Hz")
        M = len(items)
        dtype = first.prior_mean.dtype
        if log_prior is None:
            log_prior = torch.full((M,), -torch.log(torch.tensor(float(M))).item(), dtype=dtype)
        log_prior = torch.as_tensor(log_prior, dtype=dtype).reshape(-1)
        if log_prior.shape != (M,) or torch.isnan(log_prior).any() or not bool(torch.isfinite(log_prior).any()):
            raise ValueError(f"MotionDatabase: log_prior must be {M} log probabilities, got {log_prior.tolist()}")
        self.register_buffer("log_prior", log_prior - torch.logsumexp(log_prior, 0))

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.models[0].joint_names)

    @property
    def rate(self) -> float:
        return float(self.models[0].rate)

    def __len__(self) -> int:
        return len(self.models)

    def __getitem__(self, name: str) -> TrajectoryModel:
        if name not in self.names:
            raise KeyError(f"no model {name!r} in the database; it holds {self.names}")
        return self.models[self.names.index(name)]

    def stacked(self) -> StackedModels:
        """All models padded to a common latent size and evaluable as ``(*B, M, ...)`` (a snapshot)."""
        return StackedModels(list(self.models), self.names)

    def log_prob(self, y: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """Shape: ``y`` ``(*B, T, D)``, ``s`` ``(*B, M, T)``; returns ``(*B, M)``."""
        return self.stacked().log_prob(y, s)

    @classmethod
    def from_aligned(cls, data: Mapping[str, tuple[torch.Tensor, torch.Tensor]], model: str = "ppca",
                     joint_names: Sequence[str] = (), rate: float = 100.0,
                     log_prior: torch.Tensor | None = None, **options: Any) -> "MotionDatabase":
        """Fit one model per label on aligned demonstrations.

        Args:
            data: ``{label: (demos (n, N, D), durations (n,) seconds)}``, optionally with a third element, the
                mask of observed samples (EM only).
            model: ``"ppca"`` or ``"promp"`` (see :data:`MODELS`).
            joint_names, rate: of the demonstrations. log_prior: optional ``(M,)``.
            **options: constructor options of the model (``n_latent``, ``n_basis``, ...) plus ``method``
                (``"closed_form"``/``"em"``) and ``calibrate`` (bool: run ``calibrate_noise`` on each label).
        """
        if model not in MODELS:
            raise ValueError(f"MotionDatabase.from_aligned: unknown model {model!r}; choose from {sorted(MODELS)}")
        calibrate = bool(options.pop("calibrate", False))
        fit_kw = {k: options.pop(k) for k in _FIT_KEYS if k in options}
        fitted = []
        for label, pair in data.items():
            if not isinstance(pair, (tuple, list)) or len(pair) not in (2, 3):
                raise ValueError(f"MotionDatabase.from_aligned: {label!r} must map to (demos, durations) or "
                                 "(demos, durations, mask)")
            demos, durations = pair[0], pair[1]
            mask = pair[2] if len(pair) == 3 else None
            try:
                one = MODELS[model](**options)
            except TypeError as error:
                raise ValueError(
                    f"MotionDatabase.from_aligned: bad {model} options {sorted(options)}: {error}"
                ) from None
            try:
                one.fit(demos, durations, joint_names, rate, mask=mask, **fit_kw)
            except ValueError as error:
                raise ValueError(f"motion {label!r}: {error}") from None
            if calibrate:
                one.calibrate_noise(torch.as_tensor(demos), durations)
            fitted.append((str(label), one))
        return cls(fitted, log_prior)

    # ----- portable file -------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        from torchmotion import __version__

        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "torchmotion_version": __version__,
            "names": list(self.names),
            "log_prior": self.log_prior.detach().clone(),
            "joint_names": list(self.joint_names),
            "rate": self.rate,
            "durations": [float(m.duration) for m in self.models],
            "models": [
                {"class": type(m).__name__, "config": m.config(), "fit_options": dict(m._fit_options),
                 "joint_names": list(m.joint_names), "rate": float(m.rate), "state": m.state_tensors()}
                for m in self.models
            ],
        }

    def save(self, path: str | os.PathLike) -> Path:
        """Write the portable file atomically; returns its path."""
        path = Path(path)
        with atomic_open(path, "wb") as handle:
            torch.save(self.to_dict(), handle)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "MotionDatabase":
        """Read a file written by :meth:`save` (``weights_only`` safe; clear errors on anything else)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"motion database file not found: {path}")
        try:
            raw = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as error:  # torch.load raises many types on bad bytes (KeyError, EOFError, ...)
            raise DatabaseFormatError(
                f"{path}: cannot read a torchmotion motion database (truncated or not a torch file): {error}"
            ) from None
        return cls.from_dict(raw, source=str(path))

    @classmethod
    def from_dict(cls, raw: Any, source: str = "<dict>") -> "MotionDatabase":
        if not isinstance(raw, dict) or raw.get("format") != FORMAT:
            found = raw.get("format") if isinstance(raw, dict) else type(raw).__name__
            raise DatabaseFormatError(f"{source}: not a torchmotion motion database (format {found!r}, "
                                      f"expected {FORMAT!r})")
        version = raw.get("format_version")
        if not isinstance(version, int) or version < 1:
            raise DatabaseFormatError(f"{source}: bad format_version {version!r}")
        if version > FORMAT_VERSION:
            raise DatabaseFormatError(f"{source}: written with database format version {version}; this torchmotion "
                                      f"reads up to version {FORMAT_VERSION} (upgrade torchmotion)")
        try:
            names, entries, log_prior = raw["names"], raw["models"], raw["log_prior"]
            models = []
            for name, entry in zip(names, entries, strict=True):
                kind = entry["class"]
                if kind not in _BY_CLASS:
                    raise DatabaseFormatError(f"{source}: model {name!r} has unknown class {kind!r}; "
                                              f"known: {sorted(_BY_CLASS)}")
                model = _BY_CLASS[kind](**entry["config"])
                model.load_state_tensors(entry["state"], entry["joint_names"], entry["rate"])
                model._fit_options = dict(entry.get("fit_options", {}))
                models.append((name, model))
        except DatabaseFormatError:
            raise
        except (KeyError, TypeError, ValueError) as error:
            raise DatabaseFormatError(
                f"{source}: malformed motion database ({type(error).__name__}: {error})"
            ) from None
        return cls(models, log_prior)

    def extra_repr(self) -> str:
        return f"names={self.names}, joints={list(self.joint_names)}, rate={self.rate}"
