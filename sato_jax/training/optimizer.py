"""Learning-rate schedules and the AdamW optimizer with global-norm clipping (paper Sec. 5, SPEC §5)."""

from __future__ import annotations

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


def make_optimizer(train_cfg: TrainConfig) -> optax.GradientTransformation:
    """``clip_by_global_norm(clip_norm)`` (if > 0) followed by AdamW on the schedule."""
    adamw = optax.adamw(
        learning_rate=make_lr_schedule(train_cfg),
        b1=train_cfg.adam_b1,
        b2=train_cfg.adam_b2,
        eps=train_cfg.adam_eps,
        weight_decay=train_cfg.weight_decay,
        mask=_decay_mask,
    )
    if train_cfg.clip_norm > 0:
        return optax.chain(optax.clip_by_global_norm(train_cfg.clip_norm), adamw)
    return adamw
