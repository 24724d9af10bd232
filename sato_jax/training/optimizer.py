"""Learning-rate schedules and the AdamW optimizer with global-norm clipping (paper Sec. 5, SPEC §5).

The optimizer is optax's ``chain(clip_by_global_norm, adamw)`` — its state tree, its arithmetic —
written as one update that also carries the train step's NaN guard (:class:`FiniteGuarded`): a step
whose loss or gradient is not finite changes nothing, by scalars (gradient 0, the moments' decays 1,
the learning rate 0) inside the same per-parameter expression, instead of a select between the old
and the new params, moments and counters afterwards. The same numbers to float rounding; for the
TPU compiler one parameter's update is one fusion without the select, which is what cost (the
stage-1 step's optimizer fusions lower in ~37 % of their CPU time for v5e:4x4: docs/tpu.md).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax

from sato_jax.model import layer_stacking
from sato_jax.training.config import TrainConfig


def make_lr_schedule(train_cfg: TrainConfig) -> optax.Schedule:
    """Step → learning rate (float32 scalar).

    ``cosine``: linear warm-up ``lr / warmup_steps`` → ``lr`` over ``warmup_steps``, then cosine decay to ``min_lr`` at
    ``steps`` (stages I/II: 1e-4 → 1e-5). ``constant``: warm-up then ``lr`` (stage III: 1e-5).
    """
    warmup = train_cfg.warmup_steps
    # Warm-up starts at lr / warmup rather than 0, so the first update is not wasted.
    warmup_start = train_cfg.lr / max(warmup, 1)
    if train_cfg.schedule == "constant":
        if warmup == 0:
            return optax.constant_schedule(train_cfg.lr)
        return optax.join_schedules(
            [
                optax.linear_schedule(warmup_start, train_cfg.lr, warmup),
                optax.constant_schedule(train_cfg.lr),
            ],
            [warmup],
        )
    # decay_steps counts the warm-up; keep it > warmup so a short run still has a valid schedule.
    return optax.warmup_cosine_decay_schedule(
        init_value=warmup_start,
        peak_value=train_cfg.lr,
        warmup_steps=warmup,
        decay_steps=max(train_cfg.steps, warmup + 1),
        end_value=train_cfg.min_lr,
    )


def _decay_mask(params):
    """Weight decay on matrices/embeddings only; norms' scales and biases are not decayed.

    A stacked parameter (``model.scan_layers``) counts without its leading "layers" axis, so both
    layouts decay the same weights.
    """

    def decayed(path, p):
        return jnp.ndim(p) - layer_stacking.is_stacked_path(path) >= 2

    return jax.tree_util.tree_map_with_path(decayed, params)


class FiniteGuarded(optax.GradientTransformationExtraArgs):
    """An optax transformation whose ``update(grads, state, params, finite=...)`` takes the step's
    NaN-guard flag (bool[]): when it is False the updates are zeros and the state comes back equal
    to the input (as floats: an entry that is exactly -0.0 may come back +0.0, from adding a zero).
    :func:`sato_jax.training.train_step.make_train_step` passes the flag to such an optimizer and
    selects the old state itself for any other."""


def make_optimizer(train_cfg: TrainConfig) -> FiniteGuarded:
    """``clip_by_global_norm(clip_norm)`` (if > 0) followed by AdamW on the schedule, the NaN guard
    inside (:class:`FiniteGuarded`).

    State: exactly ``optax.chain(optax.clip_by_global_norm(c), optax.adamw(..., mask=))``'s (or
    ``optax.adamw``'s without clipping), so checkpoints written before this form restore; with
    ``finite`` True the updates are that chain's operations in its order, equal to float rounding
    (XLA may contract a multiply-add differently: ``tests/test_training_optimizer.py``).
    """
    schedule = make_lr_schedule(train_cfg)
    reference = optax.adamw(
        learning_rate=schedule,
        b1=train_cfg.adam_b1,
        b2=train_cfg.adam_b2,
        eps=train_cfg.adam_eps,
        weight_decay=train_cfg.weight_decay,
        mask=_decay_mask,
    )
    clip_norm = train_cfg.clip_norm
    if clip_norm > 0:
        reference = optax.chain(optax.clip_by_global_norm(clip_norm), reference)
    b1, b2, eps, weight_decay = (
        train_cfg.adam_b1,
        train_cfg.adam_b2,
        train_cfg.adam_eps,
        train_cfg.weight_decay,
    )

    def update(grads, state, params=None, *, finite: Any = True, **extra_args):
        del extra_args
        if params is None:
            raise ValueError("this AdamW needs params (weight decay): call update(grads, state, params)")
        clip_state, adamw_state = state if clip_norm > 0 else (None, state)
        adam, masked, schedule_state = adamw_state
        finite = jnp.asarray(finite, jnp.bool_)
        if clip_norm > 0:  # optax.clip_by_global_norm's arithmetic
            norm_squared = optax.tree.norm(grads, squared=True)
            trigger = jnp.squeeze(jnp.sqrt(norm_squared) < clip_norm)
            norm = jnp.sqrt(jnp.where(trigger, 1.0, norm_squared))
        # The guard as scalars: Python constants selected, so a finite step computes what optax does.
        keep_b1, new_b1 = jnp.where(finite, b1, 1.0), jnp.where(finite, 1 - b1, 0.0)
        keep_b2, new_b2 = jnp.where(finite, b2, 1.0), jnp.where(finite, 1 - b2, 0.0)
        count_inc = optax.safe_increment(adam.count)
        correct_b1, correct_b2 = 1 - b1**count_inc, 1 - b2**count_inc  # bias corrections
        step_size = jnp.where(finite, -1 * schedule(schedule_state.count), 0.0)
        decayed = _decay_mask(params)

        def one(g, mu, nu, p, decay):
            """(update, mu, nu) of one parameter: one elementwise expression."""
            if clip_norm > 0:
                g = jax.lax.select(trigger, g, (g / norm.astype(g.dtype)) * clip_norm)
            g = jnp.where(finite, g, jnp.zeros_like(g))  # 0 * NaN would still be NaN
            mu = new_b1 * g + keep_b1 * mu
            nu = new_b2 * (g**2) + keep_b2 * nu
            u = (mu / correct_b1.astype(mu.dtype)) / (jnp.sqrt(nu / correct_b2.astype(nu.dtype) + 0.0) + eps)
            if decay:
                u = u + weight_decay * p
            return jnp.array(step_size, dtype=u.dtype) * u, mu, nu

        outer = jax.tree.structure(params)
        triples = jax.tree.map(one, grads, adam.mu, adam.nu, params, decayed)
        updates, mu, nu = jax.tree.transpose(outer, jax.tree.structure((0, 0, 0)), triples)

        def counted(count, incremented):
            return jnp.where(finite, incremented, count)

        adam = adam._replace(count=counted(adam.count, count_inc), mu=mu, nu=nu)
        schedule_state = schedule_state._replace(
            count=counted(schedule_state.count, optax.safe_increment(schedule_state.count))
        )
        adamw_state = (adam, masked, schedule_state)
        return updates, ((clip_state, adamw_state) if clip_norm > 0 else adamw_state)

    return FiniteGuarded(reference.init, update)
