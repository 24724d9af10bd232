"""Shardings of the train state and batches, sharded initialization, and global batch assembly.

Parameters follow the model's logical-axis rules (``sato_jax.model.partitioning``); optimizer
moments follow their parameter; scalars (step, counters, RNG) are replicated; batches are split
over ``data × fsdp`` on their leading axis.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import numpy as np
import optax
from jax.sharding import NamedSharding, PartitionSpec

from sato_jax.training.device_mesh import BATCH_AXES


def replicated(mesh: jax.sharding.Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def batch_sharding(mesh: jax.sharding.Mesh) -> NamedSharding:
    """Leading (batch) axis over ``data × fsdp``, everything else replicated."""
    return NamedSharding(mesh, PartitionSpec(BATCH_AXES))


def state_shardings(
    abstract_state: dict,
    param_shardings: Any,
    optimizer: optax.GradientTransformation,
    mesh: jax.sharding.Mesh,
) -> dict:
    """A NamedSharding per leaf of the train state (same tree structure as ``abstract_state``).

    ``param_shardings`` is a tree of NamedSharding matching ``abstract_state["params"]``; optimizer
    leaves that mirror a parameter (Adam's mu/nu) get that parameter's sharding.
    """
    rep = replicated(mesh)
    opt_shardings = optax.tree_map_params(
        optimizer,
        lambda _, sharding: sharding,
        abstract_state["opt_state"],
        param_shardings,
        transform_non_params=lambda _: rep,
        is_leaf=lambda x: isinstance(x, jax.ShapeDtypeStruct),
    )
    return {"step": rep, "params": param_shardings, "opt_state": opt_shardings}


def _traced(fn: Callable[[], Any]) -> Any:
    """``fn()`` run under ``jax.eval_shape``'s trace, so the jnp ops inside it are abstract (never
    executed) while its result may hold anything (here NamedShardings, which eval_shape cannot
    return: the result leaves through a closure)."""
    out = []
    jax.eval_shape(lambda: out.append(fn()))
    return out[0]


def abstract_sharded_state(
    init_state_fn: Callable[[jax.Array], dict],
    param_shardings_fn: Callable[[Any], Any],
    optimizer: optax.GradientTransformation,
    mesh: jax.sharding.Mesh,
    seed: int,
) -> tuple[dict, dict]:
    """``(abstract_state, shardings)`` of the train state from ``jax.eval_shape`` (nothing allocated).

    ``abstract_state``'s ShapeDtypeStructs carry their shardings (for restore, AOT lowering, plans).
    Nothing here runs eagerly: under ``jax.set_mesh(mesh)`` an eager op (``PRNGKey(seed)``, or the
    optimizer's ``init`` that ``optax.tree_map_params`` calls) would execute on the mesh's devices,
    which fails for devices that cannot execute (a TPU topology compiled for on a CPU host).
    """
    del seed  # the key's value does not shape the state
    key = jax.eval_shape(lambda: jax.random.PRNGKey(0))
    abstract = jax.eval_shape(init_state_fn, key)
    param_shardings = param_shardings_fn(abstract["params"])
    shardings = _traced(lambda: state_shardings(abstract, param_shardings, optimizer, mesh))
    abstract = jax.tree.map(
        lambda a, s: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=s), abstract, shardings
    )
    return abstract, shardings


def init_sharded_state(
    init_state_fn: Callable[[jax.Array], dict],
    param_shardings_fn: Callable[[Any], Any],
    optimizer: optax.GradientTransformation,
    mesh: jax.sharding.Mesh,
    seed: int,
) -> tuple[dict, dict, dict]:
    """Initialize the train state directly sharded: ``jit(init, out_shardings=...)`` over ``eval_shape``.

    No device or host ever holds an unsharded copy of the parameters.

    Args:
      init_state_fn: ``rng -> TrainState`` (see ``train_step.make_init_state``).
      param_shardings_fn: abstract params → tree of NamedSharding.

    Returns:
      ``(state, shardings, abstract_state)``; ``abstract_state`` carries the shardings (for restore).
    """
    abstract_state, shardings = abstract_sharded_state(
        init_state_fn, param_shardings_fn, optimizer, mesh, seed
    )
    state = jax.jit(init_state_fn, out_shardings=shardings)(jax.random.PRNGKey(seed))
    return state, shardings, abstract_state


def global_batch(local_batch: dict, sharding: NamedSharding) -> dict:
    """Per-process NumPy batch (leading axis = this process's examples) → global ``jax.Array`` dict.

    Every process passes its own slice; the global batch is their concatenation in process order.
    """
    return {
        key: jax.make_array_from_process_local_data(sharding, np.asarray(value))
        for key, value in local_batch.items()
    }
