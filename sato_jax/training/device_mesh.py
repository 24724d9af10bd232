"""The device mesh: config axis sizes (``data``, ``fsdp``, ``tensor``; -1 = the rest) → ``jax.sharding.Mesh``."""

from __future__ import annotations

from collections.abc import Sequence

import jax
import numpy as np
from jax.experimental import mesh_utils

from sato_jax.model.mesh_axes import MESH_AXES, MeshConfig, resolve_mesh_shape

BATCH_AXES = ("data", "fsdp")  # the global batch is split over both (FSDP is data parallel too)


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
