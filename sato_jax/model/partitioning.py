"""Logical-axis partitioning: the ONE rules table from logical names to mesh axes.

Every parameter and main activation of the model carries *logical* axis names
(``batch``, ``length``, ``embed``, ``heads``, ``kv``, ``mlp``, ``vocab``, ...). This
module maps them to the physical mesh axes ``data``, ``fsdp`` and ``tensor`` (``MESH_AXES``
of ``model/mesh_axes.py``; MaxText style): the batch is split over ``data`` × ``fsdp``, weights
are sharded over ``fsdp`` on their ``embed`` dimension (ZeRO-3 style) and over ``tensor`` on
heads / MLP / vocab.

Rules are in priority order and a mesh axis is used at most once per array (Flax's
``logical_to_mesh_axes`` semantics): an activation ``(batch, length, embed)`` gets
``(("data", "fsdp"), None, None)`` because ``fsdp`` is already taken by ``batch``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
from jax.sharding import NamedSharding, PartitionSpec

# (logical name, mesh axis or axes or None), highest priority first.
LOGICAL_AXIS_RULES: tuple[tuple[str, Any], ...] = (
    ("batch", ("data", "fsdp")),
    ("length", None),  # sequence length of decoder activations
    ("latents", None),  # condition tokens / encoder query tokens
    ("points", None),  # input points of the encoder
    ("embed", "fsdp"),  # model width: weights sharded ZeRO-3 style
    ("heads", "tensor"),
    ("kv", None),  # per-head feature dimension
    ("mlp", "tensor"),
    ("vocab", "tensor"),
    ("pool_out", "tensor"),  # output features of the shortening projection
    ("shorten", None),  # the k tokens pooled / produced by shortening / upsampling
    ("fourier", None),  # Fourier features of the input points
    ("layers", None),  # leading axis of scanned blocks' stacked params (model.scan_layers): never split
)


def logical_to_mesh_spec(
    spec: PartitionSpec | Sequence[str | None], rules=LOGICAL_AXIS_RULES
) -> PartitionSpec:
    """Map a PartitionSpec of logical names to one of mesh axes (unmatched names → None)."""
    mesh_spec = nn.logical_to_mesh_axes(tuple(spec), rules)
    return PartitionSpec(*mesh_spec)


def _mesh_spec_for(spec: PartitionSpec, mesh: jax.sharding.Mesh, rules) -> PartitionSpec:
    """Logical → mesh spec, dropping mesh axes the given mesh does not have."""

    def keep(entry):
        if entry is None:
            return None
        names = (entry,) if isinstance(entry, str) else tuple(entry)
        names = tuple(n for n in names if n in mesh.axis_names)
        if not names:
            return None
        return names[0] if len(names) == 1 else names

    return PartitionSpec(*(keep(e) for e in logical_to_mesh_spec(spec, rules)))


def logical_sharding(tree_of_specs: Any, mesh: jax.sharding.Mesh, rules=LOGICAL_AXIS_RULES) -> Any:
    """A pytree of logical PartitionSpecs → the same pytree of ``NamedSharding`` on ``mesh``."""
    return jax.tree.map(
        lambda spec: NamedSharding(mesh, _mesh_spec_for(spec, mesh, rules)),
        tree_of_specs,
        is_leaf=lambda x: isinstance(x, PartitionSpec),
    )


def constrain(x: jax.Array, axes: tuple[str | None, ...]) -> jax.Array:
    """``nn.with_logical_constraint`` with this module's rules (a no-op outside a mesh context)."""
    return nn.with_logical_constraint(x, axes, rules=LOGICAL_AXIS_RULES)
