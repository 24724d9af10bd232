"""The one YAML config reader (sato_jax.config_files): base inheritance, overrides, loading only some sections."""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from sato_jax.config import Config, load_config
from sato_jax.config_files import (
    TOP_LEVEL_KEYS,
    add_config_arguments,
    apply_overrides,
    load_sections,
    read_yaml,
)
from sato_jax.config_schema import ConfigError
from sato_jax.data.config import DataConfig
from sato_jax.model.config import ModelConfig
from sato_jax.model.mesh_axes import MeshConfig


def test_top_level_keys_are_the_composed_configs_fields():
    assert TOP_LEVEL_KEYS == tuple(f.name for f in dataclasses.fields(Config))


def test_base_file_is_inherited_and_overridden_relative_to_the_file(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "parent.yaml").write_text("data:\n  window: 64\n  num_points: 128\nname: parent\n")
    (tmp_path / "sub" / "child.yaml").write_text("base: ../parent.yaml\ndata:\n  window: 32\n")
    assert read_yaml(str(tmp_path / "sub" / "child.yaml")) == {
        "data": {"window": 32, "num_points": 128},
        "name": "parent",
        "model": {"window": 32},  # linked: each file's data.window alone sets model.window too
    }


def test_base_files_forming_a_cycle_are_one_error(tmp_path):
    (tmp_path / "a.yaml").write_text("base: b.yaml\n")
    (tmp_path / "b.yaml").write_text("base: a.yaml\n")
    with pytest.raises(ConfigError, match="form a cycle"):
        read_yaml(str(tmp_path / "a.yaml"))


def test_overrides_are_parsed_as_yaml_and_do_not_touch_the_input():
    data = {"data": {"window": 8}}
    out = apply_overrides(data, ["data.window=16", "data.filters.min_faces=3", "name=x y", "data.uv=true"])
    assert out == {
        "data": {"window": 16, "filters": {"min_faces": 3}, "uv": True},
        "name": "x y",
        "model": {"window": 16},  # config_files.LINKED_KEYS: data.window alone sets model.window
    }
    assert data == {"data": {"window": 8}}
    both = apply_overrides({}, ["data.window=16", "model.window=32"])  # both given: as given
    assert both == {"data": {"window": 16}, "model": {"window": 32}}
    with pytest.raises(ConfigError, match="key=value"):
        apply_overrides({}, ["data.window"])
    with pytest.raises(ConfigError, match="'window' is not a section"):
        apply_overrides(data, ["data.window.x=1"])


def test_a_full_config_file_loads_only_the_asked_sections_like_the_composed_config():
    sections = load_sections(
        "configs/stage2_uv.yaml", ["data.window=512"], {"data": DataConfig, "mesh": MeshConfig}
    )
    full = load_config("configs/stage2_uv.yaml", ["data.window=512"])
    assert set(sections) == {"data", "mesh"}
    assert sections["data"] == full.data and sections["data"].window == 512 and sections["mesh"] == full.mesh


def test_no_file_gives_the_schema_defaults_plus_overrides():
    (data,) = load_sections(None, ["data.window=48"], {"data": DataConfig}).values()
    assert data == dataclasses.replace(DataConfig(), window=48)


@pytest.mark.parametrize(
    "override, message",
    [
        ("data.windw=3", "configs/tiny.yaml: unknown config key 'data.windw'"),
        ("data.filters.min_facez=3", "unknown config key 'data.filters.min_facez'"),
        ("data.window=big", "data.window: expected an integer"),
        ("dta.window=3", "unknown config key 'dta'"),
    ],
)
def test_a_bad_key_of_a_loaded_section_or_the_top_level_is_one_error_naming_it(override, message):
    with pytest.raises(ConfigError) as err:
        load_sections("configs/tiny.yaml", [override], {"data": DataConfig})
    assert message in str(err.value)


def test_sections_not_asked_for_are_not_validated():
    sections = load_sections("configs/tiny.yaml", ["train.stepz=3"], {"model": ModelConfig})
    assert sections["model"] == load_config("configs/tiny.yaml").model
    with pytest.raises(ConfigError, match="train.stepz"):
        load_config("configs/tiny.yaml", ["train.stepz=3"])


def test_config_flags_parse_into_config_and_overrides():
    parser = argparse.ArgumentParser()
    add_config_arguments(parser, config_help="a file", required=False)
    assert vars(parser.parse_args([])) == {"config": None, "overrides": []}
    args = parser.parse_args(["--config", "c.yaml", "--set", "a.b=1", "--set=c=2"])
    assert (args.config, args.overrides) == ("c.yaml", ["a.b=1", "c=2"])
