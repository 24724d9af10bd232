"""The device mesh's axes: their names, the ``mesh`` config section and its sizes on N devices.

Low enough (model layer, no JAX) that the partitioning rules, the parameter summary and the
trainer's device mesh (``training/device_mesh.py``) all share one definition and one resolver.
"""

from __future__ import annotations

import dataclasses
import math

from sato_jax.config_schema import ConfigError

MESH_AXES = ("data", "fsdp", "tensor")


@dataclasses.dataclass
class MeshConfig:
    """Device-mesh axis sizes; -1 takes the remaining devices (at most one axis)."""

    data: int = -1
    fsdp: int = 1
    tensor: int = 1

    def validate(self):
        sizes = (self.data, self.fsdp, self.tensor)
        if sum(s == -1 for s in sizes) > 1:
            raise ValueError(f"at most one mesh axis may be -1, got {sizes}")
        if any(s == 0 or s < -1 for s in sizes):
            raise ValueError(f"mesh axis sizes must be positive or -1, got {sizes}")


def resolve_mesh_shape(mesh_cfg: MeshConfig, num_devices: int) -> tuple[int, int, int]:
    """Axis sizes ``(data, fsdp, tensor)`` whose product is ``num_devices``; one -1 takes the rest.
    Raises ConfigError when the sizes cannot fill exactly ``num_devices`` devices."""
    sizes = [mesh_cfg.data, mesh_cfg.fsdp, mesh_cfg.tensor]
    known = math.prod(s for s in sizes if s != -1)
    if -1 in sizes:
        if num_devices % known:
            raise ConfigError(
                f"mesh: {dict(zip(MESH_AXES, sizes))} cannot fill {num_devices} devices "
                f"({num_devices} is not divisible by {known})"
            )
        sizes[sizes.index(-1)] = num_devices // known
    if math.prod(sizes) != num_devices:
        raise ConfigError(
            f"mesh: data*fsdp*tensor = {math.prod(sizes)} but there are {num_devices} devices "
            f"(set one of mesh.data/mesh.fsdp/mesh.tensor to -1 to take the rest)"
        )
    return tuple(sizes)
