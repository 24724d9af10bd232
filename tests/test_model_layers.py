"""Layer-level tests: cached attention == full attention, RoPE, shorten/upsample alignment, FPS."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sato_jax.model.encoder import farthest_point_indices, fixed_subset, fourier_features
from sato_jax.model.hourglass import Shorten, Upsample
from sato_jax.model.layers import (
    SelfAttention,
    attend,
    dense_attention,
    init_kv_cache,
    project,
    project_each,
    rope,
    swiglu,
)


def _rand(shape, seed=0):
    return jnp.asarray(np.random.default_rng(seed).normal(size=shape), jnp.float32)


def test_position_masked_attention_equals_causal_attention():
    q, k, v = _rand((2, 7, 2, 8), 0), _rand((2, 7, 2, 8), 1), _rand((2, 7, 2, 8), 2)
    pos = jnp.broadcast_to(jnp.arange(7), (2, 7))
    for window in (None, 3):
        full = attend(q, k, v, sliding_window=window)
        masked = attend(q, k, v, pos, pos, sliding_window=window)
        np.testing.assert_allclose(full, masked, atol=1e-5)


def test_dense_attention_and_its_hand_written_gradient_equal_jax_dot_product_attention():
    q, k, v = _rand((2, 9, 3, 8), 4), _rand((2, 9, 3, 8), 5), _rand((2, 9, 3, 8), 6)
    d_out = _rand((2, 9, 3, 8), 7)
    for causal, window in ((True, None), (True, 4), (False, None)):
        local = None if window is None else (window - 1, 0)

        def reference(q, k, v, causal=causal, local=local):
            return jax.nn.dot_product_attention(q, k, v, is_causal=causal, local_window_size=local)

        def ours(q, k, v, causal=causal, window=window):
            return dense_attention(q, k, v, causal, window)

        out, vjp = jax.vjp(ours, q, k, v)
        ref_out, ref_vjp = jax.vjp(reference, q, k, v)
        np.testing.assert_allclose(out, ref_out, atol=1e-5)
        for grad, ref_grad in zip(vjp(d_out), ref_vjp(d_out)):
            np.testing.assert_allclose(grad, ref_grad, atol=1e-5)


def test_project_and_its_hand_written_gradient_equal_einsum():
    cases = [
        ("...d,df->...f", (2, 5, 3, 8), (8, 6)),
        ("btd,sdf->btsf", (2, 5, 8), (2, 8, 6)),
        ("btd,sdhk->sbthk", (2, 5, 8), (3, 8, 2, 4)),
        ("bthk,hkd->btd", (2, 5, 2, 4), (2, 4, 8)),
        ("bjrd,rde->bje", (2, 5, 3, 8), (3, 8, 6)),
    ]
    for i, (spec, x_shape, kernel_shape) in enumerate(cases):
        x, kernel = _rand(x_shape, 10 + i), _rand(kernel_shape, 20 + i)
        out, vjp = jax.vjp(lambda a, b, s=spec: project(s, a, b), x, kernel)
        ref_out, ref_vjp = jax.vjp(lambda a, b, s=spec: jnp.einsum(s, a, b), x, kernel)
        np.testing.assert_allclose(out, ref_out, atol=1e-5)
        d_out = _rand(out.shape, 30 + i)
        for grad, ref_grad in zip(vjp(d_out), ref_vjp(d_out)):
            np.testing.assert_allclose(grad, ref_grad, atol=1e-4, err_msg=spec)


def test_project_each_and_its_gradient_equal_slices_of_the_stacked_einsum():
    x, kernel = _rand((2, 5, 8), 40), _rand((3, 8, 2, 4), 41)

    def stacked(a, b):
        out = jnp.einsum("btd,sdhk->sbthk", a, b)
        return out[0], out[1], out[2]

    outs, vjp = jax.vjp(lambda a, b: project_each("btd,dhk->bthk", a, b), x, kernel)
    ref_outs, ref_vjp = jax.vjp(stacked, x, kernel)
    for out, ref_out in zip(outs, ref_outs):
        np.testing.assert_allclose(out, ref_out, atol=1e-5)
    d_outs = tuple(_rand(out.shape, 42 + i) for i, out in enumerate(outs))
    for grad, ref_grad in zip(vjp(d_outs), ref_vjp(d_outs)):
        np.testing.assert_allclose(grad, ref_grad, atol=1e-4)


def test_swiglu_and_its_hand_written_gradient_equal_autodiff_of_silu_gate_times_up():
    gate, up, d_out = _rand((3, 7, 16), 50) * 4, _rand((3, 7, 16), 51), _rand((3, 7, 16), 52)
    out, vjp = jax.vjp(swiglu, gate, up)
    ref_out, ref_vjp = jax.vjp(lambda g, u: jax.nn.silu(g) * u, gate, up)
    np.testing.assert_allclose(out, ref_out, atol=1e-6)
    for grad, ref_grad in zip(vjp(d_out), ref_vjp(d_out)):
        np.testing.assert_allclose(grad, ref_grad, atol=1e-5)


def test_one_token_steps_through_a_ring_buffer_cache_equal_the_windowed_full_pass():
    attn = SelfAttention(width=16, heads=2)
    length, window = 11, 4
    x = _rand((1, length, 16), 3)
    positions = jnp.arange(length)[None]
    params = attn.init(jax.random.key(0), x, positions)
    full = attn.apply(params, x, positions, sliding_window=window)
    cache = init_kv_cache(1, window, 2, 8)  # cache length == window: a true ring buffer
    step = jax.jit(lambda c, xt, pt: attn.apply(params, xt, pt, sliding_window=window, cache=c))
    outs = []
    for t in range(length):
        y, cache = step(cache, x[:, t : t + 1], positions[:, t : t + 1])
        outs.append(y)
    np.testing.assert_allclose(jnp.concatenate(outs, axis=1), full, atol=1e-5)
    assert sorted(np.asarray(cache["positions"][0]).tolist()) == list(range(length - window, length))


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


def test_farthest_point_sampling_picks_the_extremes_first():
    xyz = jnp.asarray([[[0, 0, 0], [0.1, 0, 0], [1, 0, 0], [0.5, 0, 0], [0, 2, 0]]], jnp.float32)
    idx = np.asarray(farthest_point_indices(xyz, 3))[0]
    assert idx.tolist() == [0, 4, 2]


def test_fixed_subset_is_deterministic_and_distinct():
    a, b = fixed_subset(100, 10, seed=3), fixed_subset(100, 10, seed=3)
    assert np.array_equal(a, b) and len(set(a.tolist())) == 10 and a.max() < 100


def test_fourier_features_shape_and_raw_input_first():
    pts = _rand((2, 5, 6), 8)
    feats = fourier_features(pts, 8)
    assert feats.shape == (2, 5, 6 * 17)
    np.testing.assert_allclose(feats[..., :6], pts)
