"""The typed config: YAML files → nested dataclasses, strictly validated.

``load_config(path, overrides=["model.width=64", ...])`` reads a YAML file (which may
name a ``base:`` file to inherit from, relative to itself), applies dotted
``key=value`` overrides (values parsed as YAML), and validates everything against the
schema. Unknown or ill-typed keys raise :class:`ConfigError` naming the key. The file
reading is ``sato_jax.config_files``'s (the one reader; a CLI low in the package loads
only its sections with ``config_files.load_sections``); this module composes the sections.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence
from typing import Any

import yaml

from sato_jax.config_files import load_validated, or_print_error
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


def config_from_dict(data: dict) -> Config:
    return from_dict(Config, data)


def load_config(path: str | None, overrides: Sequence[str] = ()) -> Config:
    """Load and validate a config. ``path=None`` starts from the schema defaults.

    ``data.window`` and ``model.window`` are one setting: an override of either, or a file of the
    ``base:`` chain that sets one of them alone, sets both (``config_files.LINKED_KEYS``); a config
    in which they still differ is a ConfigError naming both (a sampler windowed by ``model.window``
    would attend further back than the model trained on, or less far).
    """
    cfg = load_validated(path, overrides, config_from_dict)  # config_files.LINKED_KEYS: one sets both
    if cfg.data.window != cfg.model.window:
        where = f"{path}: " if path else ""
        raise ConfigError(
            f"{where}data.window ({cfg.data.window}) and model.window ({cfg.model.window}) differ: they are "
            f"one setting (the sampler's windows follow the training windows); set model.window to "
            f"{cfg.data.window}, the windows the data is cut to, or both to another value"
        )
    return cfg


def dump_config(cfg: Any, path: str) -> None:
    """Write the resolved config as YAML (re-loadable with :func:`load_config`)."""
    with open(path, "w") as f:
        yaml.safe_dump(to_dict(cfg), f, sort_keys=False)


def load_config_for_cli(args: argparse.Namespace) -> Config | None:
    """``load_config(args.config, args.overrides)`` (flags from ``config_files.add_config_arguments``); on a
    ConfigError prints ``error: ...`` (one line, stderr) and returns None, so a CLI can ``return 2``."""
    return or_print_error(lambda: load_config(args.config, args.overrides))
