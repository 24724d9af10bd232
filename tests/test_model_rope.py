"""Rotary position embedding: norm-preserving, relative, the half-split rotation."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from sato_jax.model.rope import rope


def _rand(shape, seed=0):
    return jnp.asarray(np.random.default_rng(seed).normal(size=shape), jnp.float32)


def test_rope_preserves_norm_and_makes_scores_depend_on_relative_position():
    q, k = _rand((1, 1, 1, 8), 4), _rand((1, 1, 1, 8), 5)

    def score(pq, pk):
        rq = rope(q, jnp.array([[pq]]), 10000.0)
        rk = rope(k, jnp.array([[pk]]), 10000.0)
        return float(jnp.sum(rq * rk))

    np.testing.assert_allclose(jnp.linalg.norm(rope(q, jnp.array([[5]]), 1e4)), jnp.linalg.norm(q), rtol=1e-6)
    np.testing.assert_allclose(score(3, 1), score(10, 8), rtol=1e-5)
    assert abs(score(3, 1) - score(3, 2)) > 1e-4


def test_rope_rotates_each_pair_of_halves_by_position_times_frequency():
    x, positions = _rand((2, 5, 3, 8), 6), jnp.array([[0, 1, 2, 3, 4], [7, 3, 9, 1, 0]])
    freq = 100.0 ** (-np.arange(4) / 4)
    angle = np.asarray(positions, np.float64)[..., None, None] * freq  # [B, T, 1, Dh/2]
    x1, x2 = np.split(np.asarray(x, np.float64), 2, axis=-1)
    expected = np.concatenate(
        [x1 * np.cos(angle) - x2 * np.sin(angle), x2 * np.cos(angle) + x1 * np.sin(angle)], axis=-1
    )
    np.testing.assert_allclose(rope(x, positions, 100.0), expected, atol=1e-5)
