"""Attention: position-masked == causal, dense kernel and its VJP, ring-buffer KV cache."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sato_jax.model.attention import (
    AttentionKernel,
    SelfAttention,
    attend,
    blockwise_attention,
    dense_attention,
)
from sato_jax.model.kv_cache import init_kv_cache


def _rand(shape, seed=0):
    return jnp.asarray(np.random.default_rng(seed).normal(size=shape), jnp.float32)


def _out_and_grads(f, args, d_out):
    """``f(*args)`` and its input cotangents for ``d_out``, in one jitted program (op-by-op eager
    dispatch compiles each op of the blockwise loops on its own: slower)."""

    @jax.jit
    def run(args, d_out):
        out, vjp = jax.vjp(f, *args)
        return out, vjp(d_out)

    return run(tuple(args), d_out)


def test_position_masked_attention_equals_causal_attention():
    q, k, v = _rand((2, 7, 2, 8), 0), _rand((2, 7, 2, 8), 1), _rand((2, 7, 2, 8), 2)
    pos = jnp.broadcast_to(jnp.arange(7), (2, 7))
    for window in (None, 3):
        full, masked = jax.jit(
            lambda q, k, v, window=window: (
                attend(q, k, v, sliding_window=window),
                attend(q, k, v, pos, pos, sliding_window=window),
            )
        )(q, k, v)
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

        out, grads = _out_and_grads(ours, (q, k, v), d_out)
        ref_out, ref_grads = _out_and_grads(reference, (q, k, v), d_out)
        np.testing.assert_allclose(out, ref_out, atol=1e-5)
        for grad, ref_grad in zip(grads, ref_grads):
            np.testing.assert_allclose(grad, ref_grad, atol=1e-5)


def test_one_token_steps_through_a_ring_buffer_cache_equal_the_windowed_full_pass():
    attn = SelfAttention(width=16, heads=2)
    length, window = 11, 4
    x = _rand((1, length, 16), 3)
    positions = jnp.arange(length)[None]
    params = jax.jit(attn.init)(jax.random.key(0), x, positions)
    full = jax.jit(lambda x, p: attn.apply(params, x, p, sliding_window=window))(x, positions)
    cache = init_kv_cache(1, window, 2, 8)  # cache length == window: a true ring buffer
    step = jax.jit(lambda c, xt, pt: attn.apply(params, xt, pt, sliding_window=window, cache=c))
    outs = []
    for t in range(length):
        y, cache = step(cache, x[:, t : t + 1], positions[:, t : t + 1])
        outs.append(y)
    np.testing.assert_allclose(jnp.concatenate(outs, axis=1), full, atol=1e-5)
    assert sorted(np.asarray(cache["positions"][0]).tolist()) == list(range(length - window, length))


def test_segmented_attention_equals_attention_within_each_segment_for_both_kernels():
    """Packed rows: each segment attends only to itself (self: causal, cross: its own keys)."""
    from sato_jax.model.attention import AttentionKernel

    q, k, v = _rand((1, 12, 2, 8), 8), _rand((1, 12, 2, 8), 9), _rand((1, 12, 2, 8), 10)
    segments = jnp.asarray([[1, 1, 1, 1, 1, 2, 2, 2, 3, 3, 3, 0]])
    d_out = _rand((1, 12, 2, 8), 11)
    for kernel in (AttentionKernel("dense"), AttentionKernel("blockwise", block_q=4, block_kv=4)):
        out, grads = _out_and_grads(
            lambda q, k, v, kernel=kernel: attend(
                q, k, v, implementation=kernel, q_segments=segments, k_segments=segments
            ),
            (q, k, v),
            d_out,
        )
        for lo, hi in ((0, 5), (5, 8), (8, 11)):
            part = slice(lo, hi)
            alone, alone_grads = _out_and_grads(
                lambda q, k, v: attend(q, k, v), (q[:, part], k[:, part], v[:, part]), d_out[:, part]
            )
            np.testing.assert_allclose(out[:, part], alone, atol=1e-5)
            for grad, ref in zip(grads, alone_grads):
                np.testing.assert_allclose(grad[:, part], ref, atol=1e-5)
    # Cross-attention: queries of segment s see exactly the keys of segment s, in any order.
    keys, values = _rand((1, 6, 2, 8), 12), _rand((1, 6, 2, 8), 13)
    key_segments = jnp.asarray([[1, 1, 2, 2, 3, 3]])
    for kernel in ("dense", "blockwise"):
        cross = jax.jit(
            lambda q, k, v, kernel=kernel: attend(
                q, k, v, causal=False, implementation=kernel, q_segments=segments, k_segments=key_segments
            )
        )(q, keys, values)
        for seg, part in ((1, slice(0, 5)), (2, slice(5, 8)), (3, slice(8, 11))):
            own = slice(2 * seg - 2, 2 * seg)
            alone = jax.jit(lambda q, k, v: attend(q, k, v, causal=False))(
                q[:, part], keys[:, own], values[:, own]
            )
            np.testing.assert_allclose(cross[:, part], alone, atol=1e-5)


def test_a_query_that_sees_no_key_gets_zero_and_zero_gradient_from_every_kernel():
    """Dense and blockwise agree on rows without a visible key: 0 out (not the mean of every value,
    other segments' included), zero and finite gradients, every other row unchanged."""
    q, d_out = _rand((2, 12, 2, 8), 8), _rand((2, 12, 2, 8), 14)
    keys, values = _rand((2, 6, 2, 8), 12), _rand((2, 6, 2, 8), 13)
    q_seg = jnp.asarray([[1, 1, 1, 1, 1, 2, 2, 2, 3, 3, 3, 0]])  # segment 0 has no key
    k_seg = jnp.asarray([[1, 1, 2, 2, 3, 3]])
    q_pos = jnp.broadcast_to(jnp.arange(12) + 6, (2, 12))
    k_pos = jnp.stack([jnp.arange(6), jnp.full((6,), -1)])  # row 1: an empty cache, nothing to see
    cases = {  # name: (attend's keyword arguments, the rows [batch, query] that see no key)
        "cross, segments": (dict(causal=False, q_segments=q_seg, k_segments=k_seg), (slice(None), 11)),
        "positions": (dict(q_positions=q_pos, k_positions=k_pos), (1, slice(None))),
    }
    for name, (kwargs, blind) in cases.items():
        runs = []
        for kernel in ("dense", AttentionKernel("blockwise", block_q=4, block_kv=4)):
            out, grads = _out_and_grads(
                lambda q, k, v, kernel=kernel, kwargs=kwargs: attend(
                    q, k, v, implementation=kernel, **kwargs
                ),
                (q, keys, values),
                d_out,
            )
            np.testing.assert_array_equal(np.asarray(out)[blind], 0, err_msg=name)
            np.testing.assert_array_equal(np.asarray(grads[0])[blind], 0, err_msg=name)
            assert all(np.isfinite(np.asarray(g)).all() for g in grads), name
            assert np.abs(np.asarray(out)).sum() > 0, name  # the other rows are not zeroed
            runs.append((out, *grads))
        for dense, blockwise in zip(*runs):
            np.testing.assert_allclose(dense, blockwise, atol=1e-5, err_msg=name)
    # The position-free kernels: a window of 0 keys hides every key from every query.
    self_q, self_k, self_v = _rand((1, 9, 2, 8), 1), _rand((1, 9, 2, 8), 2), _rand((1, 9, 2, 8), 3)
    for kernel in (
        lambda q, k, v: dense_attention(q, k, v, True, 0),
        lambda q, k, v: blockwise_attention(q, k, v, sliding_window=0, block_q=4, block_kv=4),
    ):
        out, grads = _out_and_grads(kernel, (self_q, self_k, self_v), _rand((1, 9, 2, 8), 4))
        np.testing.assert_array_equal(out, 0)
        for grad in grads:
            np.testing.assert_array_equal(grad, 0)


def test_cross_attention_in_head_groups_equals_all_heads_at_once_with_gradients():
    """CrossAttention(head_groups=G) projects K/V for H/G heads per scan step: same output and the
    same gradients for the queries, the condition tokens and every kernel (dense and blockwise;
    and packed segments)."""
    from sato_jax.model.attention import CrossAttention

    x, cond, d_out = _rand((2, 5, 16), 20), _rand((2, 40, 12), 21), _rand((2, 5, 16), 22)
    q_seg = jnp.asarray([[1, 1, 2, 2, 2]] * 2)
    k_seg = jnp.asarray([[1] * 15 + [2] * 25])
    layers = {g: CrossAttention(16, 12, 4, head_groups=g) for g in (1, 2, 4)}
    params = layers[1].init(jax.random.PRNGKey(0), x, cond)
    for impl in ("dense", AttentionKernel("blockwise", block_q=4, block_kv=8)):
        for segments in (None, (q_seg, k_seg)):
            runs = {}
            for groups in (1, 2, 4):
                layer = layers[groups].clone(attention_impl=impl)
                runs[groups] = _out_and_grads(
                    lambda p, x, c, layer=layer, segments=segments: layer.apply(p, x, c, segments),
                    (params, x, cond),
                    d_out,
                )
            reference = jax.tree.leaves(runs[1])
            for groups in (2, 4):
                for got, want in zip(jax.tree.leaves(runs[groups]), reference, strict=True):
                    np.testing.assert_allclose(got, want, atol=2e-5, rtol=1e-5, err_msg=f"{impl} {groups}")
    assert float(jnp.abs(runs[1][1][2]).sum()) > 0  # the condition tokens do get a gradient
    with np.testing.assert_raises_regex(ValueError, "head_groups=3 does not divide heads=4"):
        CrossAttention(16, 12, 4, head_groups=3).init(jax.random.PRNGKey(0), x, cond)
