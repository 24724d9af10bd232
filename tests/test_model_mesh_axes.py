"""The mesh axes (sato_jax.model.mesh_axes): one set of names, one resolver of the sizes on N devices."""

from __future__ import annotations

import pytest

from sato_jax.config_schema import ConfigError
from sato_jax.model.mesh_axes import MESH_AXES, MeshConfig, resolve_mesh_shape
from sato_jax.model.partitioning import LOGICAL_AXIS_RULES


@pytest.mark.parametrize(
    "sizes, devices, want",
    [
        ((-1, 1, 1), 8, (8, 1, 1)),
        ((2, -1, 2), 8, (2, 2, 2)),
        ((1, 1, -1), 4, (1, 1, 4)),
        ((2, 2, 2), 8, (2, 2, 2)),
    ],
)
def test_mesh_shape_minus_one_takes_the_remaining_devices(sizes, devices, want):
    assert resolve_mesh_shape(MeshConfig(*sizes), devices) == want


@pytest.mark.parametrize("sizes, devices", [((3, -1, 1), 8), ((2, 2, 1), 8), ((2, 2, 4), 8)])
def test_mesh_shape_that_cannot_fill_the_devices_is_a_config_error(sizes, devices):
    with pytest.raises(ConfigError, match="mesh"):
        resolve_mesh_shape(MeshConfig(*sizes), devices)


def test_the_rules_table_maps_only_to_the_mesh_axes():
    targets = set()
    for _, axes in LOGICAL_AXIS_RULES:
        targets |= set((axes,) if isinstance(axes, str) else axes or ())
    assert targets == set(MESH_AXES)
