"""The optimizer (sato_jax.training.optimizer): optax's clip + AdamW with the NaN guard inside."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from sato_jax.config import load_config
from sato_jax.training.optimizer import FiniteGuarded, _decay_mask, make_lr_schedule, make_optimizer


def _train_cfg(clip_norm: float):
    return load_config(
        None,
        [
            f"train.clip_norm={clip_norm}",
            "train.warmup_steps=2",
            "train.steps=8",
            "train.lr=0.01",
            "train.weight_decay=0.1",
        ],
    ).train


def _optax_reference(tc) -> optax.GradientTransformation:
    adamw = optax.adamw(
        make_lr_schedule(tc),
        b1=tc.adam_b1,
        b2=tc.adam_b2,
        eps=tc.adam_eps,
        weight_decay=tc.weight_decay,
        mask=_decay_mask,
    )
    return optax.chain(optax.clip_by_global_norm(tc.clip_norm), adamw) if tc.clip_norm > 0 else adamw


def _params(rng):
    return {
        "w": jnp.asarray(rng.normal(size=(3, 4)), jnp.float32),  # decayed
        "b": jnp.asarray(rng.normal(size=(4,)), jnp.float32),  # not decayed
    }


@pytest.mark.parametrize("clip_norm", [1.0, 0.0])
def test_the_update_follows_optax_clip_then_adamw_step_after_step(clip_norm):
    tc = _train_cfg(clip_norm)
    ours, reference = make_optimizer(tc), _optax_reference(tc)
    assert isinstance(ours, FiniteGuarded)
    rng = np.random.default_rng(0)
    ours_params = reference_params = _params(rng)
    ours_state, reference_state = ours.init(ours_params), reference.init(reference_params)
    # The same state tree as optax's chain: checkpoints of either restore into the other.
    assert jax.tree.structure(ours_state) == jax.tree.structure(reference_state)
    ours_update = jax.jit(lambda g, s, p: ours.update(g, s, p, finite=True))
    reference_update = jax.jit(reference.update)
    for step in range(8):
        # Alternate gradients under and far over the clip norm, through warm-up and decay.
        scale = 5.0 if step % 2 else 0.05
        grads = jax.tree.map(
            lambda x, scale=scale: jnp.asarray(rng.normal(size=x.shape) * scale, jnp.float32), ours_params
        )
        ours_updates, ours_state = ours_update(grads, ours_state, ours_params)
        reference_updates, reference_state = reference_update(grads, reference_state, reference_params)
        ours_params = optax.apply_updates(ours_params, ours_updates)
        reference_params = optax.apply_updates(reference_params, reference_updates)
        for got, want in zip(
            jax.tree.leaves((ours_updates, ours_params, ours_state)),
            jax.tree.leaves((reference_updates, reference_params, reference_state)),
        ):
            # Float rounding only (XLA may contract a multiply-add differently).
            np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=2e-6, atol=1e-9)
    assert int(ours_state[1][0].count if clip_norm else ours_state[0].count) == 8


@pytest.mark.parametrize("clip_norm", [1.0, 0.0])
def test_a_non_finite_step_gives_zero_updates_and_the_state_bit_for_bit(clip_norm):
    tc = _train_cfg(clip_norm)
    optimizer = make_optimizer(tc)
    rng = np.random.default_rng(1)
    params = _params(rng)
    state = optimizer.init(params)
    update = jax.jit(lambda g, s, p, finite: optimizer.update(g, s, p, finite=finite))
    grads = jax.tree.map(lambda x: jnp.asarray(rng.normal(size=x.shape), jnp.float32), params)
    _, state = update(grads, state, params, True)  # non-zero moments and counts to keep
    poisoned = jax.tree.map(lambda g: g.at[0].set(jnp.nan), grads)
    poisoned["b"] = poisoned["b"].at[1].set(jnp.inf)
    updates, kept = update(poisoned, state, params, False)
    for leaf in jax.tree.leaves(updates):
        assert np.all(np.asarray(leaf) == 0)
    new_params = optax.apply_updates(params, updates)
    for got, want in zip(jax.tree.leaves((new_params, kept)), jax.tree.leaves((params, state))):
        assert np.asarray(got).tobytes() == np.asarray(want).tobytes()
    # The same call with finite=True moves everything: the flag is what held it.
    moved, _ = update(grads, state, params, True)
    assert all(np.any(np.asarray(leaf) != 0) for leaf in jax.tree.leaves(moved))


def test_update_without_params_is_one_clear_error():
    optimizer = make_optimizer(_train_cfg(1.0))
    params = _params(np.random.default_rng(2))
    with pytest.raises(ValueError, match="needs params"):
        optimizer.update(params, optimizer.init(params))
