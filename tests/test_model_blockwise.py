"""Blockwise (flash-style) attention == dense attention; kernel choice; splash (Pallas interpret);
config aliases and remat policies; the whole model with blockwise == dense."""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_model import TINY_OVERRIDES

import sato_jax.model as model_lib
from sato_jax.config import load_config
from sato_jax.model.attention import (
    AttentionKernel,
    attend,
    blockwise_attention,
    dense_attention,
    resolve_impl,
    splash_attention,
)
from sato_jax.model.testing import quick_params
from sato_jax.tokenizer import vocab

# test_model's tiny model, with one encoder self-attention block (blockwise there too).
TINY = [*TINY_OVERRIDES, "model.encoder.num_layers=1", "model.levels=[1, 1, 1]", "model.shortening=[3]"]


def _rand(shape, seed, dtype=jnp.float32):
    return jnp.asarray(np.random.default_rng(seed).normal(size=shape), dtype)


def _vjp_pair(f, g, args, d_out):
    """Outputs and input cotangents of ``f`` and ``g``, in one jitted program (op-by-op eager
    dispatch of the blockwise loops compiled twice as much)."""

    @jax.jit
    def run(args, d_out):
        out_f, vjp_f = jax.vjp(f, *args)
        out_g, vjp_g = jax.vjp(g, *args)
        return (out_f, out_g), list(zip(vjp_f(d_out), vjp_g(d_out)))

    return run(tuple(args), d_out)


def _max_err(a, b):
    return float(jnp.max(jnp.abs(a.astype(jnp.float32) - b.astype(jnp.float32))))


# (causal, window, T, S, block_q, block_kv): odd lengths, lengths below one block, windows
# narrower / wider than a block, cross with padded keys (S % block_kv != 0).
CASES = [
    (True, None, 37, 37, 16, 16),
    (True, None, 37, 37, 16, 8),
    (True, 5, 37, 37, 16, 8),
    (True, 20, 37, 37, 8, 16),
    (True, None, 7, 7, 16, 16),
    (False, None, 37, 50, 16, 16),
    (False, None, 8, 81, 4, 32),
    (False, None, 37, 37, 64, 64),
]


@pytest.mark.parametrize("causal, window, t, s, bq, bkv", CASES)
def test_blockwise_equals_dense_values_and_gradients_fp32(causal, window, t, s, bq, bkv):
    q, k, v = _rand((2, t, 2, 8), 0), _rand((2, s, 2, 8), 1), _rand((2, s, 2, 8), 2)
    d_out = _rand((2, t, 2, 8), 3)

    def ours(q, k, v):
        return blockwise_attention(q, k, v, causal=causal, sliding_window=window, block_q=bq, block_kv=bkv)

    def dense(q, k, v):
        return dense_attention(q, k, v, causal, window)

    (out, ref), grads = _vjp_pair(ours, dense, (q, k, v), d_out)
    assert _max_err(out, ref) < 1e-5
    for got, want in grads:
        assert _max_err(got, want) < 1e-5


@pytest.mark.parametrize("causal, window", [(True, None), (True, 9), (False, None)])
def test_blockwise_equals_dense_in_bfloat16_within_bf16_rounding(causal, window):
    t = 37
    q, k, v = (_rand((1, t, 2, 16), i, jnp.bfloat16) for i in range(3))
    d_out = _rand((1, t, 2, 16), 3, jnp.bfloat16)

    def ours(q, k, v):
        return blockwise_attention(q, k, v, causal=causal, sliding_window=window, block_q=16, block_kv=8)

    def exact(q, k, v):  # float32 reference
        f32 = [x.astype(jnp.float32) for x in (q, k, v)]
        return dense_attention(*f32, causal, window)

    (out, ref), grads = _vjp_pair(ours, lambda *a: exact(*a).astype(jnp.bfloat16), (q, k, v), d_out)
    dense_bf16 = dense_attention(q, k, v, causal, window)
    # bf16 has an 8-bit mantissa: both kernels sit within a few bf16 ulps of the float32 result.
    assert out.dtype == jnp.bfloat16
    assert _max_err(out, ref) < 0.05 and _max_err(dense_bf16, ref) < 0.05
    for got, want in grads:
        assert _max_err(got, want) < 0.1


@pytest.mark.parametrize("window", [None, 4])
def test_blockwise_position_masked_equals_the_dense_masked_path(window):
    # The cached prefill: positions with empty (−1) key slots; every query sees its own key.
    t, s = 21, 29
    q, k, v = _rand((2, t, 2, 8), 4), _rand((2, s, 2, 8), 5), _rand((2, s, 2, 8), 6)
    q_pos = jnp.broadcast_to(jnp.arange(t) + 3, (2, t))
    k_pos = jnp.concatenate([jnp.arange(s - 5), jnp.full((5,), -1)])  # last slots empty
    k_pos = jnp.stack([k_pos, jnp.roll(k_pos, 7)])  # another ring order in row 1
    d_out = _rand((2, t, 2, 8), 7)

    def ours(q, k, v):
        return attend(
            q, k, v, q_pos, k_pos, sliding_window=window, implementation=AttentionKernel("blockwise", 8, 8)
        )

    def dense(q, k, v):
        return attend(q, k, v, q_pos, k_pos, sliding_window=window, implementation="dense")

    (out, ref), grads = _vjp_pair(ours, dense, (q, k, v), d_out)
    assert _max_err(out, ref) < 1e-5
    for got, want in grads:
        assert _max_err(got, want) < 1e-5


@pytest.mark.parametrize("window", [1, 3, 6])
def test_sliding_window_with_segment_ids_dense_equals_blockwise_and_each_segment_alone(window):
    # Packed rows under a sliding window: the band and the segment mask together, both kernels.
    t = 22
    segments = jnp.asarray([[1] * 9 + [2] * 7 + [3] * 5 + [0]])
    q, k, v = _rand((1, t, 2, 8), 20), _rand((1, t, 2, 8), 21), _rand((1, t, 2, 8), 22)
    d_out = _rand((1, t, 2, 8), 23)

    def run(kernel):
        return lambda q, k, v: attend(
            q, k, v, sliding_window=window, implementation=kernel, q_segments=segments, k_segments=segments
        )

    (out, ref), grads = _vjp_pair(run(AttentionKernel("blockwise", 4, 4)), run("dense"), (q, k, v), d_out)
    assert _max_err(out, ref) < 1e-5
    for got, want in grads:
        assert _max_err(got, want) < 1e-5
    for part in (slice(0, 9), slice(9, 16), slice(16, 21)):
        alone = dense_attention(q[:, part], k[:, part], v[:, part], True, window)
        assert _max_err(out[:, part], alone) < 1e-5


def test_blockwise_never_materialises_the_scores():
    t, bq, bkv = 2048, 128, 256
    q = jax.ShapeDtypeStruct((1, t, 2, 16), jnp.float32)

    def loss(q, k, v, impl):
        return attend(q, k, v, implementation=AttentionKernel(impl, bq, bkv)).sum()

    def temp_bytes(impl):
        grad = jax.jit(jax.grad(loss, argnums=(0, 1, 2)), static_argnums=3)
        return grad.lower(q, q, q, impl).compile().memory_analysis().temp_size_in_bytes

    dense, blockwise = temp_bytes("dense"), temp_bytes("blockwise")
    assert dense >= 2 * t * t * 4  # [H, T, T] float32 scores at least once
    assert blockwise < dense / 10


def test_auto_picks_cudnn_on_gpu_for_bf16_splash_on_tpu_blockwise_elsewhere():
    assert resolve_impl("auto", jnp.bfloat16, "gpu") == "cudnn"
    assert resolve_impl("auto", jnp.float16, "gpu") == "cudnn"
    assert resolve_impl("auto", jnp.float32, "gpu") == "blockwise"
    assert resolve_impl("auto", jnp.bfloat16, "tpu") == "splash"
    assert resolve_impl("auto", jnp.float32, "cpu") == "blockwise"
    assert resolve_impl("xla", jnp.float32, "cpu") == "dense"
    with pytest.raises(ValueError, match="unknown attention"):
        resolve_impl("flash", jnp.float32, "cpu")


@pytest.mark.parametrize(
    "causal, window, t, s", [(True, None, 200, 200), (True, 50, 200, 200), (False, None, 200, 300)]
)
def test_splash_attention_in_pallas_interpret_mode_equals_dense(causal, window, t, s):
    q, k, v = _rand((1, t, 2, 64), 8), _rand((1, s, 2, 64), 9), _rand((1, s, 2, 64), 10)
    d_out = _rand((1, t, 2, 64), 11)

    def ours(q, k, v):
        return splash_attention(q, k, v, causal=causal, sliding_window=window, interpret=True, block=128)

    def dense(q, k, v):
        return dense_attention(q, k, v, causal, window)

    (out, ref), grads = _vjp_pair(ours, dense, (q, k, v), d_out)
    assert _max_err(out, ref) < 1e-5
    for got, want in grads:
        assert _max_err(got, want) < 1e-5


def test_legacy_config_values_load_with_a_deprecation_note():
    with pytest.warns(FutureWarning, match="attention_impl: xla is deprecated, use dense"):
        cfg = load_config(None, ["model.attention_impl=xla"]).model
    assert cfg.attention_impl == "dense"
    with pytest.warns(FutureWarning, match="remat: true is deprecated, use full"):
        assert load_config(None, ["model.remat=true"]).model.remat == "full"
    with pytest.warns(FutureWarning, match="remat: false is deprecated, use none"):
        assert load_config(None, ["model.remat=false"]).model.remat == "none"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cfg = load_config(None, ["model.remat=dots_saveable", "model.attention_impl=blockwise"]).model
    assert (cfg.remat, cfg.attention_impl) == ("dots_saveable", "blockwise")
    assert load_config(None).model.attention_impl == "auto"
    with pytest.raises(ValueError, match="remat"):
        load_config(None, ["model.remat=some_policy"])


def _grads_and_logits(cfg, params, tokens, points, window=None):
    apply = model_lib.create(cfg)[1]

    def loss(p):
        logits = apply(p, tokens, points, sliding_window=window)[..., : vocab.VOCAB_SIZE]
        return jnp.sum(jnp.tanh(logits) * jnp.cos(jnp.arange(vocab.VOCAB_SIZE) * 0.1)), logits

    (_, logits), grads = jax.jit(jax.value_and_grad(loss, has_aux=True))(params)
    return logits, grads


BLOCKS = ["model.attention_block_q=8", "model.attention_block_kv=16"]


def _whole_model_inputs():
    rng = np.random.default_rng(0)
    tokens = jnp.asarray(rng.integers(0, vocab.VOCAB_SIZE, (2, 37)), jnp.int32)
    points = jnp.asarray(rng.normal(size=(2, 40, 6)) * 0.3, jnp.float32)  # 40 keys: padded blocks
    return tokens, points


@pytest.mark.parametrize("window", [None, 5])
def test_whole_model_blockwise_equals_dense_logits_and_gradients(window):
    dense = load_config(None, TINY + ["model.attention_impl=dense"]).model
    blockwise = load_config(None, TINY + ["model.attention_impl=blockwise"] + BLOCKS).model
    params = quick_params(dense)
    tokens, points = _whole_model_inputs()
    logits_d, grads_d = _grads_and_logits(dense, params, tokens, points, window)
    logits_b, grads_b = _grads_and_logits(blockwise, params, tokens, points, window)
    np.testing.assert_allclose(logits_b, logits_d, atol=2e-5, rtol=1e-5)
    for a, b in zip(jax.tree.leaves(grads_b), jax.tree.leaves(grads_d)):
        # float32 summation order differs: error relative to the leaf's scale (|grad| up to ~20).
        assert _max_err(a, b) <= 1e-5 * max(1.0, float(jnp.max(jnp.abs(b))))


def test_remat_policies_give_the_same_gradients():
    # The reference is the whole-model test's blockwise program (window None): the same config and
    # inputs, so the run's persistent compilation cache compiles it once for both tests.
    base = load_config(None, TINY + ["model.attention_impl=blockwise"] + BLOCKS).model
    params = quick_params(base)
    tokens, points = _whole_model_inputs()
    _, want = _grads_and_logits(base, params, tokens, points)
    for policy in ("dots_saveable",):
        cfg = load_config(
            None, TINY + ["model.attention_impl=blockwise", *BLOCKS, f"model.remat={policy}"]
        ).model
        _, got = _grads_and_logits(cfg, params, tokens, points)
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            assert _max_err(a, b) <= 1e-5 * max(1.0, float(jnp.max(jnp.abs(b))))


SPLASH_ON_A_MESH = """
import jax, jax.numpy as jnp, numpy as np
from jax.sharding import NamedSharding, PartitionSpec as P
from sato_jax.model.attention import dense_attention, splash_attention
mesh = jax.make_mesh((1, 2, 2), ("data", "fsdp", "tensor"))
rng = np.random.default_rng(0)
q, k, v, do = (jnp.asarray(rng.normal(size=(2, 200, 2, 64)), jnp.float32) for _ in range(4))
with jax.set_mesh(mesh):
    sh = NamedSharding(mesh, P(("data", "fsdp"), None, "tensor", None))
    q, k, v, do = (jax.device_put(x, sh) for x in (q, k, v, do))
    def grads(fn):
        return jax.jit(lambda q, k, v: jax.vjp(fn, q, k, v))(q, k, v)
    out, vjp = grads(lambda *a: splash_attention(*a, causal=True, sliding_window=50, block=128))
    ref, ref_vjp = grads(lambda *a: dense_attention(*a, True, 50))
    err = float(jnp.abs(out - ref).max())
    gerr = max(float(jnp.abs(a - b).max()) for a, b in zip(vjp(do), ref_vjp(do)))
    # Packed rows: the segment ids travel into the per-shard kernel with the batch split.
    from sato_jax.model.attention import attend
    seg = jax.device_put(jnp.asarray(np.repeat([[1, 2, 0]], [90, 80, 30], axis=1).repeat(2, 0)),
                         NamedSharding(mesh, P(("data", "fsdp"), None)))
    packed = lambda impl: lambda *a: attend(*a, implementation=impl, q_segments=seg, k_segments=seg)
    out, vjp = grads(packed("splash"))
    ref, ref_vjp = grads(packed("dense"))
    err = max(err, float(jnp.abs(out - ref).max()))
    gerr = max([gerr] + [float(jnp.abs(a - b).max()) for a, b in zip(vjp(do), ref_vjp(do))])
assert err < 1e-5 and gerr < 1e-5, (err, gerr)
print("ok")
"""


def test_splash_attention_runs_per_shard_on_a_mesh_in_interpret_mode():
    # A Pallas call is opaque to the SPMD partitioner: splash_attention wraps it in shard_map
    # (batch over data x fsdp, heads over tensor). 4 forced CPU devices, interpret mode.
    import os
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    # The test run's XLA flags (conftest.py: -O0) with 4 devices added: compiled as the rest of the run.
    xla_flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=4".strip()
    env = dict(os.environ, XLA_FLAGS=xla_flags, PYTHONPATH=root)
    proc = subprocess.run(
        [sys.executable, "-c", SPLASH_ON_A_MESH],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0 and "ok" in proc.stdout, proc.stderr[-2000:]


def test_blockwise_propagates_nan_inputs_like_dense():
    # A NaN key or value must poison the rows that see it (as dense does), never come out as 0:
    # the train step's NaN guard relies on it.
    q = jnp.ones((1, 16, 2, 4))
    k = jnp.ones((1, 16, 2, 4)).at[0, 5].set(jnp.nan)
    v = jnp.ones((1, 16, 2, 4))
    for causal in (False, True):  # causal: rows before position 5 stay finite
        out = blockwise_attention(q, k, v, causal=causal, block_q=4, block_kv=8)
        ref = dense_attention(q, k, v, causal=causal)
        np.testing.assert_array_equal(np.isnan(np.asarray(out)), np.isnan(np.asarray(ref)))
    assert np.isnan(np.asarray(blockwise_attention(q, k, v, causal=False))).all()


@pytest.mark.parametrize("causal, window", [(True, None), (True, 50), (False, None)])
def test_splash_with_packed_segment_ids_equals_dense_segmented_attention(causal, window):
    """attend(..., "splash") with packed rows' segment ids (Pallas interpret mode) == the dense
    kernel's segment mask, outputs and gradients, all finite; without a causal mask the row
    padding's queries (segment 0, no condition tokens of their own) get 0 and zero gradient."""
    from sato_jax.model.attention import attend

    t, s = (200, 200) if causal else (200, 130)
    q, d_out = _rand((2, t, 2, 64), 12), _rand((2, t, 2, 64), 13)
    k, v = _rand((2, s, 2, 64), 14), _rand((2, s, 2, 64), 15)
    q_seg = jnp.asarray(np.repeat([[1, 2, 3, 0]], [70, 60, 50, 20], axis=1).repeat(2, axis=0))
    k_seg = q_seg if causal else jnp.asarray(np.repeat([[1, 2, 3]], [40, 50, 40], axis=1))
    kw = dict(causal=causal, sliding_window=window, q_segments=q_seg, k_segments=k_seg)

    def ours(q, k, v):
        return attend(q, k, v, implementation="splash", **kw)

    def dense(q, k, v):
        return attend(q, k, v, implementation="dense", **kw)

    (out, ref), grads = _vjp_pair(ours, dense, (q, k, v), d_out)
    assert _max_err(out, ref) < 1e-5
    for got, want in grads:
        assert np.isfinite(np.asarray(got)).all() and _max_err(got, want) < 1e-5
    if not causal:
        np.testing.assert_array_equal(np.asarray(out)[:, 180:], 0)
        np.testing.assert_array_equal(np.asarray(grads[0][0])[:, 180:], 0)
    jaxpr = str(jax.make_jaxpr(ours)(q, k, v))
    assert "pallas_call" in jaxpr and "while" not in jaxpr  # splash itself, not the blockwise loop
