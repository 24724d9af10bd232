"""Flax model: point-cloud encoder + hourglass decoder (SPEC §4).

``init, apply = sato_jax.model.create(cfg.model)``; see :mod:`sato_jax.model.model`.
"""

from sato_jax.model.model import (
    ModelFunctions,
    SatoModel,
    abstract_params,
    build,
    create,
    example_inputs,
    param_logical_axes,
    param_shapes,
)
from sato_jax.model.partitioning import LOGICAL_AXIS_RULES, logical_sharding, logical_to_mesh_spec

__all__ = [
    "LOGICAL_AXIS_RULES",
    "ModelFunctions",
    "SatoModel",
    "abstract_params",
    "build",
    "create",
    "example_inputs",
    "logical_sharding",
    "logical_to_mesh_spec",
    "param_logical_axes",
    "param_shapes",
]
