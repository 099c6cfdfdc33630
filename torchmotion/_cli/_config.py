"""The typed config options of ``fit``, ``evaluate`` and ``predict``: the syntax of ``train/tune.py``.

A config file (``--config``, the evaluation format of :mod:`torchmotion.evaluation.config`) is read over the
defaults, then every key can be overridden on the command line with a dotted option, ``--online.q_deg 12``,
``--evaluation.folds 2``, ``--align.method linear``, ``--labels '[squat, stoop]'``, typed and checked by
jsonargparse (the parser behind LightningCLI); ``--print_config`` prints the merged config as YAML (a file
``--config`` reads back) and exits. The options are derived from :data:`~torchmotion.evaluation.config.DEFAULTS`
and, for ``online``, from the fields of :class:`~torchmotion.online.OnlineConfig`, so a key added there is an
option here.

Precedence, lowest first: the defaults, the config file, its ``quick`` block (``evaluate --quick``), a tuned
file's online values (``--tuned``, or ``predict``'s exported checkpoint), the dotted options.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import re
import typing
from typing import Any, Optional

#: blocks of overrides applied by ``evaluate --quick`` and the test suite's tiny run: config files only
FILE_ONLY = ("quick", "tiny")


@functools.lru_cache(maxsize=1)
def online_fields() -> dict[str, tuple[Any, Any, str]]:
    """``name -> (type, default, help)`` of every :class:`OnlineConfig` field, help from its docstring."""
    from torchmotion.online import OnlineConfig

    hints = typing.get_type_hints(OnlineConfig)
    helps = _attribute_docs(OnlineConfig.__doc__ or "")
    def default(f: dataclasses.Field) -> Any:
        return f.default_factory() if f.default is dataclasses.MISSING else f.default

    return {f.name: (hints[f.name], default(f), helps.get(f.name, "")) for f in dataclasses.fields(OnlineConfig)}


def _attribute_docs(doc: str) -> dict[str, str]:
    """The ``Attributes:`` entries of a Google-style docstring (``a, b: text`` documents both), plain text."""
    out: dict[str, str] = {}
    section = doc.split("Attributes:", 1)[-1] if "Attributes:" in doc else ""
    names: list[str] = []
    for line in section.splitlines():
        entry = re.match(r"^ {8}(\w+(?:, \w+)*): (.*)$", line)
        if entry:
            names = entry.group(1).split(", ")
            for name in names:
                out[name] = entry.group(2)
        elif line.startswith(" " * 12) and names:
            for name in names:
                out[name] += " " + line.strip()
        elif line.strip():
            names = []
    return {k: re.sub(r"(?::\w+:)?`+([^`]*)`+", r"\1", v) for k, v in out.items()}


def _leaves(defaults: dict, prefix: str = "") -> dict[str, Any]:
    """Dotted key -> default of every option: nested blocks with fields are walked, an empty block (options
    passed on to a loader or constructor) and ``models`` (replaced whole, never merged) are one dict option."""
    out: dict[str, Any] = {}
    for key, value in defaults.items():
        dotted = prefix + key
        if not prefix and key in FILE_ONLY + ("online",):
            continue
        if isinstance(value, dict) and value and dotted != "models":
            out.update(_leaves(value, dotted + "."))
        else:
            out[dotted] = value
    return out


def _type_of(default: Any) -> Any:
    if default is None:
        return Any  # parsed as YAML: null, a number, a list...
    if isinstance(default, bool):
        return bool
    if isinstance(default, (int, float, str)):
        return type(default)
    return Optional[dict] if isinstance(default, dict) else Optional[list]


def options(keys: tuple[str, ...] | None) -> dict[str, tuple[Any, Any, str]]:
    """``dotted key -> (type, default, help)`` of the config options under ``keys`` (None: all)."""
    from torchmotion.evaluation.config import DEFAULTS

    table = {k: (_type_of(v), v, "") for k, v in _leaves(DEFAULTS).items()}
    table.update({f"online.{k}": v for k, v in online_fields().items()})
    if keys is None:
        return table
    return {k: v for k, v in table.items() if any(k == g or k.startswith(g + ".") for g in keys)}


def _get(cfg: dict, dotted: str) -> Any:
    for part in dotted.split("."):
        cfg = cfg[part]
    return cfg


def _set(cfg: dict, dotted: str, value: Any) -> None:
    *parents, last = dotted.split(".")
    for part in parents:
        cfg = cfg.setdefault(part, {})
    cfg[last] = value


def _accepts(kind: Any, value: Any) -> bool:
    if kind is Any:
        return True
    if kind is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if kind in (Optional[dict], Optional[list]):
        return value is None or isinstance(value, typing.get_args(kind)[0])
    if kind in (bool, str):
        return isinstance(value, kind)
    # any other annotation of an OnlineConfig field (Optional[float], Literal[...]): jsonargparse's own check
    from jsonargparse import ArgumentParser

    parser = ArgumentParser(exit_on_error=False, allow_abbrev=False)
    parser.add_argument("--value", type=kind)
    try:
        parser.parse_object({"value": value})
    except Exception:  # noqa: BLE001 - jsonargparse raises several kinds; any means "not this type"
        return False
    return True


def effective(cfg: dict, keys: tuple[str, ...] | None) -> dict[str, Any]:
    """Dotted key -> the value ``cfg`` gives it (online: the OnlineConfig default where the config has none).

    Raises:
        ConfigError: a value of the wrong type, naming the file (``cfg["_path"]``) and the key.
    """
    from torchmotion.evaluation.config import ConfigError

    where = cfg.get("_path") or "config"
    values = {}
    for key, (kind, default, _) in options(keys).items():
        if key.startswith("online."):
            value = (cfg.get("online") or {}).get(key.split(".", 1)[1], default)
        else:
            value = _get(cfg, key)
        if not _accepts(kind, value):
            name = getattr(kind, "__name__", None) or str(kind).replace("typing.", "")
            raise ConfigError(f"{where}: {key} must be {name}, got {value!r} ({type(value).__name__})")
        values[key] = value
    unknown = set(cfg.get("online") or {}) - set(online_fields())
    if unknown and (keys is None or "online" in keys):
        raise ConfigError(f"{where}: unknown key(s) online.{', online.'.join(sorted(unknown))}; "
                          f"expected OnlineConfig fields {sorted(online_fields())}")
    return values


def add_arguments(parser, values: dict[str, Any], keys: tuple[str, ...] | None) -> None:
    """Add ``--<dotted key>`` for every option, defaulting to ``values`` (the file's merged config)."""
    # nargs="?": jsonargparse hands a bare --print_config on as --print_config= (its own takes flags)
    parser.add_argument("--print_config", nargs="?", const="", default=argparse.SUPPRESS, metavar="",
                        help="print the merged config (defaults, --config file, overrides) as YAML and exit")
    for key, (kind, _, text) in options(keys).items():
        parser.add_argument(f"--{key}", type=kind, default=values[key], help=text or f"config key {key}")


def apply(cfg: dict, namespace, keys: tuple[str, ...] | None) -> dict:
    """``cfg`` with the parsed option values; ``online`` keeps only what differs from OnlineConfig's defaults
    (so a report lists the changed settings)."""
    import copy

    out = copy.deepcopy(cfg)
    online = {}
    for key, (_, default, _) in options(keys).items():
        value = namespace[key]
        if key.startswith("online."):
            if value != default:
                online[key.split(".", 1)[1]] = value
        else:
            _set(out, key, value)
    if keys is None or "online" in keys:
        out["online"] = online
    return out


def dump(namespace, keys: tuple[str, ...] | None) -> str:
    """The parsed options as a YAML config (every online field, defaults included)."""
    import yaml

    class Dumper(yaml.SafeDumper):
        pass

    # blocks one key a line, lists on one line as in configs/paper.yaml
    Dumper.add_representer(list, lambda d, v: d.represent_sequence("tag:yaml.org,2002:seq", v, flow_style=True))
    tree: dict = {}
    for key in options(keys):
        _set(tree, key, namespace[key])
    return yaml.dump(tree, Dumper=Dumper, sort_keys=False, default_flow_style=False)


def own_namespace(namespace, keys: tuple[str, ...] | None) -> argparse.Namespace:
    """The subcommand's own options (``--out``, ``--quick``...) as a plain namespace."""
    groups = {k.split(".", 1)[0] for k in options(keys)} | {"print_config"}
    return argparse.Namespace(**{k: v for k, v in vars(namespace).items() if k not in groups})
