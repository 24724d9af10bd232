"""YAML config files → plain dicts → validated sections: the one reader every config-reading CLI uses.

A file may name a ``base:`` file (relative to itself) whose keys it inherits and overrides; dotted
``key=value`` overrides (values parsed as YAML) apply on top. Bottom layer (it imports only
``config_schema``), so a CLI low in the package can load *just the sections it needs*::

    load_sections(path, ["data.filters.min_faces=100"], {"data": DataConfig})  # → {"data": DataConfig(...)}

while ``sato_jax.config.load_config`` builds the whole composed ``Config`` from the same dict.
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

import yaml

from sato_jax.config_schema import ConfigError, coerce

T = TypeVar("T")

# The top-level keys of a full config file: the fields of sato_jax.config.Config (tests/test_config.py
# checks they agree). Known here so a partial loader tolerates the sections it does not build but still
# names a misspelt one.
TOP_LEVEL_KEYS = ("name", "model", "data", "train", "checkpoint", "mesh", "sampling")


def _deep_merge(base: dict, update: dict) -> dict:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


# data.window (the training windows' length) and model.window (what the sampler takes them to be:
# its per-depth windows are the ones each depth saw in training) are one setting: a file of a base:
# chain, or the overrides, that sets one of them alone sets the other to the same value
# (``sato_jax.config.load_config`` then refuses a config in which they still differ).
LINKED_KEYS = (("data", "window"), ("model", "window"))


def _linked(set_here: dict[tuple[str, str], object], merged: dict) -> dict:
    """``merged`` with the partner of the one linked key a layer (a file, the overrides) set alone
    given that value; ``set_here``: the LINKED_KEYS the layer set, with their values."""
    if len(set_here) != 1:
        return merged
    ((given, value),) = set_here.items()
    section, key = next(k for k in LINKED_KEYS if k != given)
    if isinstance(merged.get(section, {}), dict):
        merged = {**merged, section: {**merged.get(section, {}), key: value}}
    return merged


def read_yaml(path: str, seen: tuple[str, ...] = ()) -> dict:
    """The mapping in YAML file ``path`` with its ``base:`` chain merged in (the file's keys win)."""
    path = os.path.abspath(path)
    if path in seen:
        raise ConfigError(f"{path}: 'base' files form a cycle: {' -> '.join(seen + (path,))}")
    try:
        with open(path) as f:
            data = yaml.safe_load(f)
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping, got {type(data).__name__}")
    base = data.pop("base", None)
    if base is not None:
        if not isinstance(base, str):
            raise ConfigError(f"{path}: 'base' must be a file path, got {base!r}")
        parent = read_yaml(os.path.join(os.path.dirname(path), base), seen + (path,))
    set_here = {
        k: data[k[0]][k[1]] for k in LINKED_KEYS if isinstance(data.get(k[0]), dict) and k[1] in data[k[0]]
    }
    return _linked(set_here, data if base is None else _deep_merge(parent, data))


def apply_overrides(data: dict, overrides: Sequence[str]) -> dict:
    """Apply ``a.b.c=value`` strings (value parsed as YAML) to a copy of a nested dict."""
    data = copy.deepcopy(data)  # a deep copy: the caller's nested sections stay as they were
    linked: dict[tuple, object] = {}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not of the form key=value")
        key, raw = item.split("=", 1)
        key = key.strip()
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            value = raw
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"override {key!r}: '{part}' is not a section")
            node = child
        node[parts[-1]] = value
        if tuple(parts) in LINKED_KEYS:
            linked[tuple(parts)] = value  # the last override of each wins, as for any key
    return _linked(linked, data)


def load_validated(path: str | None, overrides: Sequence[str], build: Callable[[dict], T]) -> T:
    """``build(dict of the file + overrides)``; ``path=None`` starts from ``{}`` (the schema defaults).
    A ConfigError of ``build`` is re-raised with the file's path in front."""
    data = apply_overrides(read_yaml(path) if path else {}, overrides)
    try:
        return build(data)
    except ConfigError as err:
        where = f"{path}: " if path else ""
        raise ConfigError(f"{where}{err}") from None


def sections_from_dict(data: dict, sections: Mapping[str, type]) -> dict[str, Any]:
    """``{name: section dataclass built from data[name]}`` for each of ``sections`` (a missing section
    takes its defaults). Other known top-level keys are tolerated unvalidated; an unknown one raises."""
    unknown = sorted(set(data) - set(TOP_LEVEL_KEYS))
    if unknown:
        raise ConfigError(
            f"unknown config key '{unknown[0]}' (known keys in the top level: {', '.join(sorted(TOP_LEVEL_KEYS))})"
        )
    return {name: coerce(cls, data.get(name, {}), name) for name, cls in sections.items()}


def load_sections(path: str | None, overrides: Sequence[str], sections: Mapping[str, type]) -> dict[str, Any]:
    """Load and validate only ``sections`` (name → dataclass) of a config file, e.g.
    ``load_sections(path, overrides, {"data": DataConfig})["data"]``."""
    return load_validated(path, overrides, lambda data: sections_from_dict(data, sections))


def add_config_arguments(
    parser: argparse.ArgumentParser,
    *,
    config_help: str,
    example: str = "train.steps=20",
    required: bool = True,
) -> None:
    """The ``--config FILE`` and repeatable ``--set KEY=VALUE`` flags every config-reading CLI takes;
    parsed into ``args.config`` (None when not required and not given) and ``args.overrides``."""
    parser.add_argument("--config", required=required, default=None, help=config_help)
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"override a config key (dotted path, value parsed as YAML), e.g. --set {example}; repeatable",
    )


def or_print_error(load: Callable[[], T]) -> T | None:
    """``load()``; on a ConfigError prints ``error: ...`` (one line, stderr) and returns None, so a CLI
    can ``return 2``."""
    try:
        return load()
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return None
