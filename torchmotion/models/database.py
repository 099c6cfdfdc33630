"""The motion-model database: named trajectory models with prior probabilities, and its portable file.

File format (``torch.save`` of plain containers, read back with ``torch.load(weights_only=True)``, no Lightning)::

    {"format": "torchmotion.MotionDatabase", "format_version": 2, "torchmotion_version": "...",
     "names": [str], "log_prior": Tensor (M,), "joint_names": [str], "rate": float, "durations": [float],
     "models": [{"class": "PPCA" | "ProMP", "config": {constructor args}, "fit_options": {...},
                 "joint_names": [str], "rate": float, "state": {buffer name: Tensor}}],
     "checksum": {"algorithm": "sha256", "digest": hex str}}

``T_nom`` of each model is its ``duration`` buffer (also listed under ``durations`` for readers of the file).
Files are written atomically (temporary file in the same folder, then ``os.replace``).

Integrity: ``checksum`` is the SHA-256 of every other entry of the file, tensors included (:func:`content_digest`:
a canonical walk over the containers in sorted-key order, each tensor as its dtype, shape and raw bytes), so a
file changed after it was written (flipped bits on disk or in transfer, an edit) is refused at load. Version 1
files (no checksum) are refused too: their contents cannot be verified, and no version 1 file was published
(torchmotion 0.1.0 wrote them only during development); re-create them with ``torchmotion fit``. On load every
model's tensors are also checked (:func:`~torchmotion.models._validation.validate_model_state`: finite, fitting
shapes, PSD prior covariance, positive noise and duration), and the models must agree on joints and rate.
"""

from __future__ import annotations

import hashlib
import io
import os
import pickle
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from torch import nn

from torchmotion._atomic import atomic_open
from torchmotion.models._validation import validate_model_state
from torchmotion.models.base import TrajectoryModel
from torchmotion.models.ppca import PPCA
from torchmotion.models.promp import ProMP
from torchmotion.models.stacked import StackedModels

__all__ = ["MotionDatabase", "DatabaseFormatError", "MODELS", "FORMAT_VERSION", "content_digest",
           "write_database_file", "read_database_file"]

#: Model names accepted by :meth:`MotionDatabase.from_aligned` (and YAML configs).
MODELS: dict[str, type[TrajectoryModel]] = {"ppca": PPCA, "promp": ProMP}
_BY_CLASS = {cls.__name__: cls for cls in MODELS.values()}
FORMAT = "torchmotion.MotionDatabase"
FORMAT_VERSION = 2
CHECKSUM_KEY = "checksum"
_FIT_KEYS = ("method",)
_ZIP_MAGIC = b"PK\x03\x04"  # torch.save writes a zip archive
NOT_A_DATABASE = "not a torchmotion database (expected a file written by MotionDatabase.save)"


class DatabaseFormatError(ValueError):
    """A database file is unreadable, truncated, foreign, altered, or of an unsupported format version."""


def _digest_update(h, value: Any) -> None:
    """Feed one value to the hash in a canonical, type-tagged form (sorted dict keys, tensors as raw bytes)."""
    if isinstance(value, dict):
        h.update(b"d%d;" % len(value))
        for key in sorted(value, key=lambda k: (type(k).__name__, str(k))):
            _digest_update(h, key)
            _digest_update(h, value[key])
    elif isinstance(value, (list, tuple)):
        h.update(b"l%d;" % len(value))
        for item in value:
            _digest_update(h, item)
    elif isinstance(value, str):
        data = value.encode("utf-8")
        h.update(b"s%d;" % len(data) + data)
    elif isinstance(value, bool) or value is None:
        h.update(b"c" + repr(value).encode())
    elif isinstance(value, int):
        h.update(b"i" + str(value).encode() + b";")
    elif isinstance(value, float):
        h.update(b"f" + value.hex().encode() + b";")
    elif torch.is_tensor(value):
        t = value.detach().cpu().resolve_conj().resolve_neg().contiguous().reshape(-1)
        data = t.view(torch.uint8).numpy().tobytes() if t.numel() else b""
        h.update(f"t{t.dtype};{tuple(value.shape)};{len(data)};".encode() + data)
    else:
        raise TypeError(f"a database file holds no {type(value).__name__} (found {value!r:.80})")


def content_digest(raw: dict) -> str:
    """SHA-256 (hex) of a database file's entries other than ``checksum``, tensors included (module doc)."""
    h = hashlib.sha256()
    _digest_update(h, {k: v for k, v in raw.items() if k != CHECKSUM_KEY})
    return h.hexdigest()


def write_database_file(raw: dict, path: str | os.PathLike) -> Path:
    """``torch.save`` a database dict (:meth:`MotionDatabase.to_dict`, possibly with extra entries) with its
    checksum, atomically; returns the path."""
    path = Path(path)
    sealed = {k: v for k, v in raw.items() if k != CHECKSUM_KEY}
    sealed[CHECKSUM_KEY] = {"algorithm": "sha256", "digest": content_digest(sealed)}
    with atomic_open(path, "wb") as handle:
        torch.save(sealed, handle)
    return path


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    return f"{type(error).__name__}: {text.splitlines()[0] if text else ''}"


def read_database_file(source: str | os.PathLike | bytes, name: str | None = None) -> dict:
    """Read a database file (a path, or its bytes) and verify its format, version and checksum.

    Returns the raw dict (with any extra entries, e.g. ``torchmotion export``'s ``online``); every failure is a
    :class:`DatabaseFormatError` naming ``name`` (default: the path).
    """
    if isinstance(source, (bytes, bytearray, memoryview)):
        data, name = bytes(source), name or "<bytes>"
    else:
        path = Path(source)
        name = name or str(path)
        if not path.is_file():
            if path.is_dir():
                raise DatabaseFormatError(f"{name}: is a folder; {NOT_A_DATABASE}")
            raise FileNotFoundError(f"motion database file not found: {name}")
        data = path.read_bytes()
    if not data.startswith(_ZIP_MAGIC):
        raise DatabaseFormatError(f"{name}: {NOT_A_DATABASE}; it is not a PyTorch zip archive "
                                  f"(starts with {data[:8]!r})")
    try:
        raw = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:  # what weights_only raises on foreign objects
        raise DatabaseFormatError(f"{name}: {NOT_A_DATABASE}; it holds Python objects a database never contains "
                                  f"(refused by weights_only loading: {_first_line(error)})") from None
    except Exception as error:  # torch.load raises many types on bad bytes (RuntimeError, KeyError, EOFError...)
        raise DatabaseFormatError(f"{name}: damaged or truncated database file (the PyTorch archive cannot be "
                                  f"read: {_first_line(error)})") from None
    return verify_database_dict(raw, name, require_checksum=True)


def verify_database_dict(raw: Any, name: str, require_checksum: bool = False) -> dict:
    """Check the format tag, the version and (when present, or ``require_checksum``) the checksum of a raw dict."""
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        found = raw.get("format") if isinstance(raw, dict) else type(raw).__name__
        hint = ""
        if isinstance(raw, dict) and "state_dict" in raw and "torchmotion" in raw:
            hint = " (this is a Lightning tuning checkpoint: `torchmotion export --checkpoint` it first)"
        raise DatabaseFormatError(f"{name}: {NOT_A_DATABASE}; its format is {found!r}, expected {FORMAT!r}{hint}")
    version = raw.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise DatabaseFormatError(f"{name}: bad format_version {version!r}")
    if version > FORMAT_VERSION:
        raise DatabaseFormatError(f"{name}: written with database format version {version}; this torchmotion "
                                  f"reads up to version {FORMAT_VERSION} (upgrade torchmotion)")
    if version < FORMAT_VERSION:
        raise DatabaseFormatError(f"{name}: database format version {version} carries no checksum, so its contents "
                                  f"cannot be verified; this torchmotion reads version {FORMAT_VERSION}: re-create "
                                  "the file with `torchmotion fit` (or `torchmotion export` of a tuning run)")
    stored = raw.get(CHECKSUM_KEY)
    if stored is None and not require_checksum:
        return raw
    if not isinstance(stored, dict) or stored.get("algorithm") != "sha256" or not isinstance(stored.get("digest"), str):
        raise DatabaseFormatError(f"{name}: no valid checksum entry (expected {{'algorithm': 'sha256', "
                                  f"'digest': ...}}, found {stored!r:.120})")
    try:
        actual = content_digest(raw)
    except TypeError as error:
        raise DatabaseFormatError(f"{name}: malformed motion database ({error})") from None
    if actual != stored["digest"]:
        raise DatabaseFormatError(f"{name}: checksum mismatch: the file was changed after it was written "
                                  f"(damaged on disk or in transfer?); stored sha256 {stored['digest'][:16]}..., "
                                  f"contents hash to {actual[:16]}...")
    return raw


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
        """Write the portable file (with its checksum) atomically; returns its path."""
        return write_database_file(self.to_dict(), path)

    @classmethod
    def load(cls, path: str | os.PathLike, name: str | None = None) -> "MotionDatabase":
        """Read a file written by :meth:`save` (``weights_only`` safe; clear errors on anything else).

        Raises:
            FileNotFoundError: no such file. DatabaseFormatError (naming ``name``, default the path): not a
            database file, damaged or truncated, changed since it was written (checksum), a format version this
            torchmotion does not read, or models whose tensors or settings are invalid.
        """
        name = name or str(path)
        return cls.from_dict(read_database_file(path, name), source=name)

    @classmethod
    def loads(cls, data: bytes, name: str = "<bytes>") -> "MotionDatabase":
        """:meth:`load` from the file's bytes (e.g. a database embedded in a tuning checkpoint)."""
        return cls.from_dict(read_database_file(bytes(data), name), source=name)

    @classmethod
    def from_dict(cls, raw: Any, source: str = "<dict>") -> "MotionDatabase":
        """Build the database from :meth:`to_dict`'s form, checking every model (its checksum too, if it has one)."""
        verify_database_dict(raw, source)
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
                if not (0 < model.rate < float("inf")):
                    raise DatabaseFormatError(f"{source}: model {name!r} has rate {model.rate!r} Hz; expected a "
                                              "positive sampling rate")
                validate_model_state(model, f"{source}: model {name!r} ({kind})")
                model._fit_options = dict(entry.get("fit_options", {}))
                models.append((name, model))
        except DatabaseFormatError:
            raise
        except (KeyError, TypeError, ValueError) as error:
            text = str(error)
            if not text.startswith(source):  # validate_model_state's messages already name the file and model
                text = f"{source}: malformed motion database ({type(error).__name__}: {text})"
            raise DatabaseFormatError(text) from None
        try:
            return cls(models, log_prior)
        except (TypeError, ValueError) as error:  # models that disagree on joints or rate, a bad log_prior
            raise DatabaseFormatError(f"{source}: {error}") from None

    def extra_repr(self) -> str:
        return f"names={self.names}, joints={list(self.joint_names)}, rate={self.rate}"
