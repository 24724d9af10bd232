"""Hourglass resampling: which outer tokens Shorten pools and where Upsample sends its vectors."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sato_jax.model.hourglass import Shorten, Upsample


def _rand(shape, seed=0):
    return jnp.asarray(np.random.default_rng(seed).normal(size=shape), jnp.float32)


def test_shorten_inner_token_j_pools_outer_tokens_jk_minus_k_plus_1_to_jk():
    k, width, length = 3, 4, 9
    shorten = Shorten(factor=k, width=width)
    x = _rand((1, length, width), 6)
    params = shorten.init(jax.random.key(0), x)
    jac = jax.jacobian(lambda x: shorten.apply(params, x))(x)  # [1, J, D, 1, L, D]
    depends = np.abs(np.asarray(jac)).sum(axis=(0, 2, 3, 5)) > 0  # [J, L]
    for j in range(length // k):
        expected = [t for t in range(length) if j * k - k + 1 <= t <= j * k]
        assert np.flatnonzero(depends[j]).tolist() == expected


def test_upsample_sends_vector_r_of_inner_token_j_to_outer_position_jk_plus_r():
    k, width = 3, 4
    up = Upsample(factor=k, width=width)
    y = _rand((1, 2, width), 7)
    params = up.init(jax.random.key(0), y)
    out = up.apply(params, y)
    expanded = up.apply(params, y, method=Upsample.expand)
    np.testing.assert_allclose(out[0, 1 * k + 2], expanded[0, 1, 2], atol=1e-6)
    jac = jax.jacobian(lambda y: up.apply(params, y))(y)  # [1, L, D, 1, J, D]
    depends = np.abs(np.asarray(jac)).sum(axis=(0, 2, 3, 5)) > 0  # [L, J]
    assert [int(np.flatnonzero(row)[0]) for row in depends] == [t // k for t in range(2 * k)]
