"""The pure train and eval steps (jit them with shardings in :mod:`sato_jax.training.sharding`).

Train state is a plain dict pytree (saved by Orbax as is)::

    {"step": int32[],                  # optimizer steps taken
     "params": PyTree,                 # the model's params (param_dtype)
     "opt_state": optax state}         # AdamW moments, clipping state, counters

Nothing in a step is random (no dropout; the data pipeline draws rotations, points and crops from
its own seed), so the state holds no RNG key.

A batch is a dict of arrays, the device keys of ``sato_jax.data.batch.batch_spec`` (the one
statement of the contract: keys, shapes, dtypes, packed or not; the host-only ``example_id`` never
gets here). Packed batches (``data.pack``) carry ``segment_ids`` and one cloud per slot; the model
gets ``segment_ids=`` then.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax
from jax.sharding import NamedSharding, PartitionSpec

from sato_jax.training.device_mesh import BATCH_AXES
from sato_jax.training.loss import masked_cross_entropy_sum
from sato_jax.training.optimizer import FiniteGuarded
from sato_jax.training.sharding import batch_sharding, replicated

ApplyFn = Callable[
    [Any, jax.Array, jax.Array], jax.Array
]  # (params, tokens [B,L], points [B,P,6]) -> [B,L,V]
TrainState = dict


def make_init_state(init_fn, optimizer: optax.GradientTransformation, window: int, num_points: int):
    """``rng (uint32[2]) -> TrainState``: params from ``init_fn`` on a batch-1 dummy input.

    The dummy forward pass only shapes the params; under ``jit`` XLA drops it (its output is unused).
    """

    def init_state(rng: jax.Array) -> TrainState:
        # Split as before the state lost its (never consumed) train key: same seed, same params.
        param_rng, _ = jax.random.split(rng)
        tokens = jnp.zeros((1, window), jnp.int32)
        points = jnp.zeros((1, num_points, 6), jnp.float32)
        params = init_fn(param_rng, tokens, points)
        return {
            "step": jnp.zeros((), jnp.int32),
            "params": params,
            "opt_state": optimizer.init(params),
        }

    return init_state


def batch_loss_sum(apply_fn: ApplyFn, params, batch: dict) -> tuple[jax.Array, jax.Array]:
    """``(loss_sum, count)`` of one (micro-)batch, packed (``segment_ids`` in it) or not."""
    packed = {"segment_ids": batch["segment_ids"]} if "segment_ids" in batch else {}
    logits = apply_fn(params, batch["inputs"], batch["points"], **packed)
    with jax.named_scope("loss"):  # named scopes: what a profile shows, nothing else
        return masked_cross_entropy_sum(logits, batch["targets"], batch["loss_mask"])


def _loss_and_grads(apply_fn: ApplyFn, params, batch: dict) -> tuple[jax.Array, jax.Array, Any]:
    """``(loss_sum, count, d loss_sum / d params)`` for one (micro-)batch."""

    def loss_sum_fn(p):
        return batch_loss_sum(apply_fn, p, batch)

    (loss_sum, count), grads = jax.value_and_grad(loss_sum_fn, has_aux=True)(params)
    return loss_sum, count, grads


def _split_micro_batches(batch: dict, grad_accum: int, mesh: jax.sharding.Mesh | None) -> dict:
    """[B, ...] → [grad_accum, B / grad_accum, ...], micro-batch i = examples i, i+A, i+2A, ...

    Strided (not contiguous) so that every micro-batch keeps examples on every data-parallel
    device: a device holding a contiguous block of B/n examples holds B/(n*A) of each micro-batch.
    """

    def split(x):
        b = x.shape[0]
        micro = x.reshape(b // grad_accum, grad_accum, *x.shape[1:]).swapaxes(0, 1)
        if mesh is not None:
            micro = jax.lax.with_sharding_constraint(
                micro, NamedSharding(mesh, PartitionSpec(None, BATCH_AXES))
            )
        return micro

    return jax.tree.map(split, batch)


def make_train_step(
    apply_fn: ApplyFn,
    optimizer: optax.GradientTransformation,
    lr_schedule: optax.Schedule,
    grad_accum: int = 1,
    mesh: jax.sharding.Mesh | None = None,
):
    """``(state, batch) -> (state, metrics)``; one optimizer update per call.

    The gradient is that of the mean cross-entropy over all counted targets of the global batch
    (micro-batches are summed before dividing, so ``grad_accum`` does not change the result beyond
    float rounding). NaN guard: if the loss or the gradient norm is not finite the returned state
    is the input state, unchanged (with :class:`FiniteGuarded`, the project's optimizer, by zero
    updates inside it: equal as floats), and ``metrics["finite"]`` is False.

    metrics (float32 scalars unless noted): ``loss``, ``grad_norm`` (before clipping), ``lr`` (used for
    this update), ``tokens`` (counted targets), ``finite`` (bool).
    """

    def train_step(state: TrainState, batch: dict) -> tuple[TrainState, dict]:
        params = state["params"]
        if grad_accum == 1:
            loss_sum, count, grads = _loss_and_grads(apply_fn, params, batch)
        else:
            micro = _split_micro_batches(batch, grad_accum, mesh)

            def accumulate(carry, micro_batch):
                loss_acc, count_acc, grads_acc = carry
                loss_sum, count, grads = _loss_and_grads(apply_fn, params, micro_batch)
                with jax.named_scope("grad_accumulate"):
                    grads_acc = jax.tree.map(lambda a, g: a + g.astype(a.dtype), grads_acc, grads)
                return (loss_acc + loss_sum, count_acc + count, grads_acc), None

            zeros = jax.tree.map(lambda p: jnp.zeros(p.shape, jnp.float32), params)
            init = (jnp.zeros((), jnp.float32), jnp.zeros((), jnp.float32), zeros)
            (loss_sum, count, grads), _ = jax.lax.scan(accumulate, init, micro)
            grads = jax.tree.map(lambda g, p: g.astype(p.dtype), grads, params)

        denom = jnp.maximum(count, 1.0)
        grads = jax.tree.map(lambda g: g / denom.astype(g.dtype), grads)
        loss = loss_sum / denom
        with jax.named_scope("grad_norm"):
            grad_norm = optax.global_norm(grads).astype(jnp.float32)
        finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm)

        with jax.named_scope("optimizer_update"):
            guarded = isinstance(optimizer, FiniteGuarded)  # the guard inside the update
            extra = {"finite": finite} if guarded else {}
            updates, opt_state = optimizer.update(grads, state["opt_state"], params, **extra)
            new_state = {
                "step": state["step"] + (finite.astype(state["step"].dtype) if guarded else 1),
                "params": optax.apply_updates(params, updates),  # guarded: zero updates if not finite
                "opt_state": opt_state,
            }
            if not guarded:  # any other optax optimizer: the old state selected back
                new_state = jax.tree.map(lambda new, old: jnp.where(finite, new, old), new_state, state)
        metrics = {
            "loss": loss,
            "grad_norm": grad_norm,
            "lr": jnp.asarray(lr_schedule(state["step"]), jnp.float32),
            "tokens": count,
            "finite": finite,
        }
        return new_state, metrics

    return train_step


def make_eval_step(apply_fn: ApplyFn):
    """``(params, batch) -> (loss_sum, count)`` float32 scalars; eval loss = Σ loss_sum / Σ count."""

    def eval_step(params, batch: dict) -> tuple[jax.Array, jax.Array]:
        return batch_loss_sum(apply_fn, params, batch)

    return eval_step


def jit_train_step(
    apply_fn: ApplyFn,
    optimizer: optax.GradientTransformation,
    lr_schedule,
    grad_accum: int,
    mesh: jax.sharding.Mesh,
    shardings: dict,
):
    """The jitted, state-donating train step with explicit shardings: what ``python -m sato_jax.train``
    runs and ``python -m sato_jax.plan`` compiles. ``(state, batch) -> (state, metrics)``."""
    return jax.jit(
        make_train_step(apply_fn, optimizer, lr_schedule, grad_accum, mesh),
        in_shardings=(shardings, batch_sharding(mesh)),
        out_shardings=(shardings, replicated(mesh)),
        donate_argnums=(0,),
    )
