"""The device mesh: config axis sizes (``data``, ``fsdp``, ``tensor``; -1 = the rest) → ``jax.sharding.Mesh``."""

from __future__ import annotations

from collections.abc import Sequence

import jax
import numpy as np
from jax.experimental import mesh_utils

from sato_jax.config_schema import ConfigError
from sato_jax.training.config import MeshConfig

MESH_AXES = ("data", "fsdp", "tensor")
BATCH_AXES = ("data", "fsdp")  # the global batch is split over both (FSDP is data parallel too)


def resolve_mesh_shape(mesh_cfg: MeshConfig, num_devices: int) -> tuple[int, int, int]:
    """Axis sizes ``(data, fsdp, tensor)`` whose product is ``num_devices``; one -1 takes the rest."""
    sizes = [mesh_cfg.data, mesh_cfg.fsdp, mesh_cfg.tensor]
    known = int(np.prod([s for s in sizes if s != -1]))
    if -1 in sizes:
        if num_devices % known:
            raise ConfigError(
                f"mesh: {dict(zip(MESH_AXES, sizes))} cannot fill {num_devices} devices "
                f"({num_devices} is not divisible by {known})"
            )
        sizes[sizes.index(-1)] = num_devices // known
    if int(np.prod(sizes)) != num_devices:
        raise ConfigError(
            f"mesh: data*fsdp*tensor = {int(np.prod(sizes))} but there are {num_devices} devices "
            f"(set one of mesh.data/mesh.fsdp/mesh.tensor to -1 to take the rest)"
        )
    return tuple(sizes)


def build_device_mesh(mesh_cfg: MeshConfig, devices: Sequence[jax.Device] | None = None) -> jax.sharding.Mesh:
    """A ``Mesh`` over ``devices`` (default: all devices of all processes) with axes ``data, fsdp, tensor``.

    ``mesh_utils.create_device_mesh`` orders devices so that the inner (tensor) axis maps to the
    fastest interconnect on TPU/GPU; on CPU it is a plain reshape.
    """
    devices = list(jax.devices() if devices is None else devices)
    shape = resolve_mesh_shape(mesh_cfg, len(devices))
    try:
        grid = mesh_utils.create_device_mesh(shape, devices=devices, allow_split_physical_axes=True)
    except (ValueError, NotImplementedError, AssertionError):
        grid = np.asarray(devices, dtype=object).reshape(shape)
    return jax.sharding.Mesh(grid, MESH_AXES)


def data_parallel_size(mesh: jax.sharding.Mesh) -> int:
    """How many ways the batch is split (``data * fsdp``)."""
    return int(np.prod([mesh.shape[a] for a in BATCH_AXES]))
