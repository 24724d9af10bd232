"""The typed config: YAML files → nested dataclasses, strictly validated.

``load_config(path, overrides=["model.width=64", ...])`` reads a YAML file (which may
name a ``base:`` file to inherit from, relative to itself), applies dotted
``key=value`` overrides (values parsed as YAML), and validates everything against the
schema. Unknown or ill-typed keys raise :class:`ConfigError` naming the key.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from collections.abc import Sequence
from typing import Any

import yaml

from sato_jax.config_schema import ConfigError, from_dict, to_dict
from sato_jax.data.config import DataConfig
from sato_jax.model.config import ModelConfig
from sato_jax.model.mesh_axes import MeshConfig
from sato_jax.sampling.config import SamplingConfig
from sato_jax.training.config import CheckpointConfig, TrainConfig

__all__ = ["Config", "ConfigError", "load_config", "config_from_dict", "to_dict", "dump_config"]


@dataclasses.dataclass
class Config:
    name: str = "unnamed"
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    data: DataConfig = dataclasses.field(default_factory=DataConfig)
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    checkpoint: CheckpointConfig = dataclasses.field(default_factory=CheckpointConfig)
    mesh: MeshConfig = dataclasses.field(default_factory=MeshConfig)
    sampling: SamplingConfig = dataclasses.field(default_factory=SamplingConfig)


def _deep_merge(base: dict, update: dict) -> dict:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _read_yaml(path: str, seen: tuple[str, ...] = ()) -> dict:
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
        parent = _read_yaml(os.path.join(os.path.dirname(path), base), seen + (path,))
        data = _deep_merge(parent, data)
    return data


def apply_overrides(data: dict, overrides: Sequence[str]) -> dict:
    """Apply ``a.b.c=value`` strings (value parsed as YAML) to a nested dict."""
    data = _deep_merge({}, data)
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
    return data


def config_from_dict(data: dict) -> Config:
    return from_dict(Config, data)


def load_config(path: str | None, overrides: Sequence[str] = ()) -> Config:
    """Load and validate a config. ``path=None`` starts from the schema defaults."""
    data = _read_yaml(path) if path else {}
    data = apply_overrides(data, overrides)
    try:
        return config_from_dict(data)
    except ConfigError as err:
        where = f"{path}: " if path else ""
        raise ConfigError(f"{where}{err}") from None


def dump_config(cfg: Any, path: str) -> None:
    """Write the resolved config as YAML (re-loadable with :func:`load_config`)."""
    with open(path, "w") as f:
        yaml.safe_dump(to_dict(cfg), f, sort_keys=False)


def add_config_arguments(
    parser: argparse.ArgumentParser, *, config_help: str, example: str = "train.steps=20"
) -> None:
    """The ``--config FILE`` (required) and repeatable ``--set KEY=VALUE`` flags every config-reading
    CLI takes; parsed into ``args.config`` and ``args.overrides`` for :func:`load_config`."""
    parser.add_argument("--config", required=True, help=config_help)
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"override a config key (dotted path, value parsed as YAML), e.g. --set {example}; repeatable",
    )


def load_config_for_cli(args: argparse.Namespace) -> Config | None:
    """``load_config(args.config, args.overrides)``; on a ConfigError prints ``error: ...`` (one line,
    stderr) and returns None, so a CLI can ``return 2``."""
    import sys

    try:
        return load_config(args.config, args.overrides)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return None
