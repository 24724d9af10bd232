"""Model tests: causality through the hourglass, equivalences, conditioning, shapes, axes, grads."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tiny_model import TINY_MODEL

import sato_jax.model as model_lib
from sato_jax.config import load_config
from sato_jax.model.blocks import DecoderBlock
from sato_jax.model.testing import quick_params
from sato_jax.tokenizer import vocab

TINY_OVERRIDES = TINY_MODEL


def small_cfg(levels, shortening, *extra):
    overrides = TINY_OVERRIDES + [f"model.levels={list(levels)}", f"model.shortening={list(shortening)}"]
    return load_config(None, overrides + list(extra)).model


def random_inputs(batch, length, num_points=16, seed=0):
    rng = np.random.default_rng(seed)
    tokens = jnp.asarray(rng.integers(0, vocab.VOCAB_SIZE, (batch, length)), jnp.int32)
    points = jnp.asarray(rng.normal(size=(batch, num_points, 6)) * 0.3, jnp.float32)
    return tokens, points


@pytest.mark.parametrize(
    "shortening",
    [[2], [3], [2, 2], [3, 3], [2, 2, 2], [3, 3, 3]],
    ids=lambda s: "k" + "x".join(map(str, s)),
)
def test_logits_before_a_perturbed_token_are_unchanged_and_after_change(shortening):
    depth = len(shortening)
    cfg = small_cfg([1] * (2 * depth + 1), shortening)
    _, apply = model_lib.create(cfg)
    product = math.prod(shortening)
    length = 2 * product + 2  # not a multiple: exercises the end padding too
    tokens, points = random_inputs(1, length)
    params = quick_params(cfg, seed=depth)  # causality must hold for any parameters
    # Perturb around every shortening boundary: multiples of each cumulative product ±1.
    boundaries = set()
    for cum in np.cumprod(shortening):
        for m in range(0, length, int(cum)):
            boundaries.update({m - 1, m, m + 1})
    ts = sorted(t for t in boundaries if 0 <= t < length)
    perturbed = np.repeat(np.asarray(tokens), len(ts), axis=0)
    perturbed[np.arange(len(ts)), ts] = (perturbed[np.arange(len(ts)), ts] + 1 + np.arange(len(ts))) % 4800
    batch = jnp.concatenate([tokens, jnp.asarray(perturbed)], axis=0)
    logits = np.asarray(jax.jit(apply)(params, batch, jnp.repeat(points, len(ts) + 1, axis=0)))
    base = logits[0]
    for row, t in enumerate(ts, start=1):
        np.testing.assert_allclose(
            logits[row, :t], base[:t], rtol=0, atol=1e-6, err_msg=f"position < {t} changed"
        )
        assert not np.allclose(logits[row, t], base[t]), f"perturbing token {t} did not change logits at {t}"


def test_one_level_hourglass_equals_plain_transformer_of_same_blocks():
    cfg = small_cfg([3], [])
    fns = model_lib.build(cfg)
    tokens, points = random_inputs(2, 11)
    params = quick_params(cfg, seed=1)
    got = fns.apply(params, tokens, points)

    block = DecoderBlock(cfg.width, cfg.encoder.width, cfg.heads, cfg.mlp, cfg.mlp_ratio, cfg.rope_theta)

    @jax.jit
    def plain_transformer(dec, tokens, cond):
        x = dec["embed"][tokens]
        positions = jnp.broadcast_to(jnp.arange(tokens.shape[1]), tokens.shape)
        for j in range(3):
            x = block.apply({"params": dec[f"level0_block{j}"]}, x, positions, cond)
        h = x * jax.lax.rsqrt(jnp.mean(x * x, -1, keepdims=True) + 1e-6) * dec["final_norm"]["scale"]
        return jnp.where(jnp.arange(cfg.vocab_size) < vocab.VOCAB_SIZE, h @ dec["head"], -jnp.inf)

    want = plain_transformer(params["decoder"], tokens, fns.encode_points(params, points))
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=2e-5, atol=2e-5)


# The tests of the module fixture below: one xdist worker (--dist loadgroup) builds it once.
on_base_model = pytest.mark.xdist_group("test_model_base_model")


@pytest.fixture(scope="module")
def base_model():
    """A 1+1+1 (k=3) model initialised with the real ``init`` (compiled once per module)."""
    cfg = small_cfg([1, 1, 1], [3])
    init, apply = model_lib.create(cfg)
    tokens, points = random_inputs(2, 9)
    return cfg, init(jax.random.key(0), tokens, points), apply, init


@on_base_model
def test_different_point_clouds_give_different_logits(base_model):
    _, params, apply, _ = base_model
    tokens, points = random_inputs(2, 9)
    _, other_points = random_inputs(2, 9, seed=7)
    a, b = apply(params, tokens, points), apply(params, tokens, other_points)
    real = slice(0, vocab.VOCAB_SIZE)
    assert np.abs(np.asarray(a[..., real] - b[..., real])).max() > 1e-3


@on_base_model
@pytest.mark.parametrize("length", [1, 2, 5, 9])
def test_apply_shapes_dtype_and_padded_ids_are_neg_inf(base_model, length):
    cfg, params, apply, _ = base_model
    tokens, points = random_inputs(2, length)
    logits = apply(params, tokens, points)
    assert logits.shape == (2, length, cfg.vocab_size) and logits.dtype == jnp.float32
    assert np.all(np.isneginf(np.asarray(logits[..., vocab.VOCAB_SIZE :])))
    assert np.all(np.isfinite(np.asarray(logits[..., : vocab.VOCAB_SIZE])))
    assert all(isinstance(leaf, jax.Array) for leaf in jax.tree.leaves(params))


@on_base_model
def test_init_is_deterministic_and_params_match_param_shapes(base_model):
    cfg, params, _, init = base_model
    tokens, points = random_inputs(2, 9)
    again = init(jax.random.key(0), tokens, points)
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), params, again))
    shapes = model_lib.param_shapes(cfg)
    assert jax.tree.map(lambda x: (x.shape, x.dtype), params) == jax.tree.map(
        lambda x: (x.shape, x.dtype), shapes
    )


@on_base_model
def test_bfloat16_compute_runs_and_stays_close_to_float32(base_model):
    cfg32, params, apply32, _ = base_model
    cfg16 = small_cfg([1, 1, 1], [3], "model.compute_dtype=bfloat16")
    tokens, points = random_inputs(2, 9)
    _, apply16 = model_lib.create(cfg16)
    a = np.asarray(apply32(params, tokens, points))[..., : vocab.VOCAB_SIZE]
    b = apply16(params, tokens, points)
    assert b.dtype == jnp.float32
    b = np.asarray(b)[..., : vocab.VOCAB_SIZE]
    assert np.all(np.isfinite(b))
    assert np.abs(a - b).max() < 0.25 * np.abs(a).max()


def test_bfloat16_param_dtype_gives_bfloat16_params_that_run():
    cfg = small_cfg([1, 1, 1], [3], "model.param_dtype=bfloat16", "model.compute_dtype=bfloat16")
    shapes = model_lib.param_shapes(cfg)  # what init returns, without compiling init
    assert {leaf.dtype for leaf in jax.tree.leaves(shapes)} == {jnp.dtype(jnp.bfloat16)}
    tokens, points = random_inputs(1, 4)
    logits = model_lib.create(cfg)[1](quick_params(cfg), tokens, points)
    assert logits.dtype == jnp.float32 and np.all(np.isfinite(np.asarray(logits[..., : vocab.VOCAB_SIZE])))


def test_param_logical_axes_cover_every_parameter_with_known_names():
    cfg = small_cfg([1, 1, 1], [3], "model.encoder.num_layers=1", "model.encoder.query_sampling=learned")
    params = model_lib.param_shapes(cfg)
    axes = model_lib.param_logical_axes(cfg)
    is_spec = lambda x: isinstance(x, jax.sharding.PartitionSpec)  # noqa: E731
    assert jax.tree.structure(axes, is_leaf=is_spec) == jax.tree.structure(
        jax.tree.map(lambda _: jax.sharding.PartitionSpec(), params), is_leaf=is_spec
    )
    known = {name for name, _ in model_lib.LOGICAL_AXIS_RULES}
    for spec, leaf in zip(jax.tree.leaves(axes, is_leaf=is_spec), jax.tree.leaves(params)):
        assert is_spec(spec) and len(spec) == leaf.ndim
        assert all(name is None or name in known for name in spec), spec
        assert any(name is not None for name in spec), f"parameter of shape {leaf.shape} has no logical name"


def test_logical_to_mesh_spec_follows_rule_priority():
    spec = model_lib.logical_to_mesh_spec(jax.sharding.PartitionSpec("batch", "length", "embed"))
    assert spec == jax.sharding.PartitionSpec(("data", "fsdp"), None, None)
    assert model_lib.logical_to_mesh_spec(("embed", "mlp")) == jax.sharding.PartitionSpec("fsdp", "tensor")


def test_tiny_config_jitted_forward_backward_gives_finite_nonzero_gradients():
    cfg = load_config("configs/tiny.yaml").model
    init, apply = model_lib.create(cfg)
    tokens, points = random_inputs(2, 33, num_points=64)
    params = init(jax.random.key(0), tokens, points)
    assert sum(leaf.size for leaf in jax.tree.leaves(params)) <= 5_000_000

    def loss_fn(p):
        logits = apply(p, tokens[:, :-1], points)
        logp = jax.nn.log_softmax(logits, axis=-1)
        return -jnp.mean(jnp.take_along_axis(logp, tokens[:, 1:, None], axis=-1))

    loss, grads = jax.jit(jax.value_and_grad(loss_fn))(params)
    assert np.isfinite(float(loss))
    leaves = jax.tree.leaves(grads)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in leaves)
    assert sum(float(jnp.abs(g).sum()) > 0 for g in leaves) == len(leaves)


def test_sliding_window_limits_receptive_field_of_one_block():
    cfg = small_cfg([1], [])
    _, apply = model_lib.create(cfg)
    tokens, points = random_inputs(1, 12)
    params = quick_params(cfg)
    window, t = 4, 10
    base = apply(params, tokens, points, sliding_window=window)
    inside = tokens.at[0, t - window + 1].add(1)
    outside = tokens.at[0, t - window].add(1)
    assert not np.allclose(apply(params, inside, points, sliding_window=window)[0, t], base[0, t])
    np.testing.assert_allclose(
        apply(params, outside, points, sliding_window=window)[0, t], base[0, t], atol=1e-5
    )
    full = apply(params, tokens, points, sliding_window=64)
    np.testing.assert_allclose(full, apply(params, tokens, points), atol=1e-5)


@on_base_model
def test_bad_inputs_raise_clear_errors(base_model):
    cfg, params, apply, _ = base_model
    tokens, points = random_inputs(1, 3)
    with pytest.raises(ValueError, match="points must be"):
        apply(params, tokens, points[..., :3])
    with pytest.raises(ValueError, match="tokens must be"):
        apply(params, tokens[0], points)
    with pytest.raises(ValueError, match="tokens must lie"):
        apply(params, tokens.at[0, 0].set(cfg.vocab_size), points)
    with pytest.raises(ValueError, match="batch"):
        apply(params, jnp.concatenate([tokens, tokens]), points)


def test_remat_gives_the_same_gradients():
    cfg = small_cfg([1, 1, 1], [3], "model.encoder.num_layers=1")
    cfg_remat = small_cfg([1, 1, 1], [3], "model.encoder.num_layers=1", "model.remat=full")
    params = quick_params(cfg)
    tokens, points = random_inputs(1, 7)

    def grads(c):
        apply = model_lib.create(c)[1]
        return jax.jit(jax.grad(lambda p: apply(p, tokens, points)[..., : vocab.VOCAB_SIZE].sum()))(params)

    for a, b in zip(jax.tree.leaves(grads(cfg)), jax.tree.leaves(grads(cfg_remat))):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)


# ----------------------------------------------------------------------------- packed rows
def _pack(sequences, clouds, length, align, slots):
    """One packed row (the layout of sato_jax.data.packing): tokens, segment_ids [1, L], points [1, S, P, 6]."""
    tokens = np.full((1, length), vocab.PAD, np.int32)
    segment_ids = np.zeros((1, length), np.int32)
    points = np.zeros((1, slots, *clouds[0].shape), np.float32)
    starts, cursor = [], 0
    for slot, (seq, cloud) in enumerate(zip(sequences, clouds)):
        end = cursor + len(seq)
        tokens[0, cursor:end] = seq
        aligned = -(-end // align) * align
        segment_ids[0, cursor:aligned] = slot + 1
        points[0, slot] = cloud
        starts.append(cursor)
        cursor = aligned
    return tokens, segment_ids, points, starts


@pytest.mark.parametrize(
    # Two depths with the dense kernel: the per-depth segment ids do not depend on the kernel, and
    # test_model_attention checks both kernels' segment masks on their own.
    "shortening,impl",
    [([3], "blockwise"), ([3], "dense"), ([2, 2], "dense")],
    ids=str,
)
def test_each_packed_segment_gets_the_logits_and_gradients_of_its_mesh_alone(shortening, impl):
    depth = len(shortening)
    cfg = small_cfg(
        [1] * (2 * depth + 1),
        shortening,
        f"model.attention_impl={impl}",
        "model.attention_block_q=8",
        "model.attention_block_kv=8",
    )
    _, apply = model_lib.create(cfg)
    params = quick_params(cfg, seed=3)
    rng = np.random.default_rng(1)
    lengths = [11, 5, 9]  # none a multiple of the alignment: alignment pads between segments
    sequences = [rng.integers(0, vocab.VOCAB_SIZE, n).astype(np.int32) for n in lengths]
    clouds = [(rng.normal(size=(16, 6)) * 0.3).astype(np.float32) for _ in lengths]
    tokens, segment_ids, points, starts = _pack(sequences, clouds, 36, math.prod(shortening), slots=4)
    real = slice(0, vocab.VOCAB_SIZE)

    # The reference: each mesh alone, one per batch row (rows never mix), its tail padded to the
    # longest; causality (tested above) keeps the padding out of the real positions' logits and
    # gradients. One jitted value-and-grad of both sides: one compilation of two hourglasses, not
    # four (eager dispatch, and one forward per mesh, made this test slow).
    alone_tokens = np.full((len(lengths), max(lengths)), vocab.PAD, np.int32)
    for row, seq in enumerate(sequences):
        alone_tokens[row, : len(seq)] = seq
    alone_points = np.stack(clouds)

    def packed_fn(p):
        logits = apply(p, tokens, points, segment_ids=segment_ids)[0, :, real]
        return sum(logits[s : s + len(q)].sum() for q, s in zip(sequences, starts)), logits

    def alone_fn(p):
        logits = apply(p, alone_tokens, alone_points)[..., real]
        return sum(logits[row, : len(q)].sum() for row, q in enumerate(sequences)), logits

    def both(p):
        return [jax.value_and_grad(f, has_aux=True)(p) for f in (packed_fn, alone_fn)]

    ((_, packed), packed_grads), ((_, alone), alone_grads) = jax.jit(both)(params)
    for row, (seq, start) in enumerate(zip(sequences, starts)):
        np.testing.assert_allclose(
            np.asarray(packed)[start : start + len(seq)], np.asarray(alone)[row, : len(seq)], atol=2e-5
        )
    for a, b in zip(jax.tree.leaves(packed_grads), jax.tree.leaves(alone_grads)):
        np.testing.assert_allclose(a, b, rtol=2e-4, atol=2e-4)


@on_base_model
def test_a_packed_segment_is_blind_to_the_tokens_and_cloud_of_its_neighbours(base_model):
    _, params, apply, _ = base_model
    rng = np.random.default_rng(2)
    sequences = [rng.integers(0, vocab.VOCAB_SIZE, n).astype(np.int32) for n in (7, 8)]
    clouds = [(rng.normal(size=(9, 6)) * 0.3).astype(np.float32) for _ in range(2)]
    tokens, segment_ids, points, starts = _pack(sequences, clouds, 18, 3, slots=2)
    base = np.asarray(apply(params, tokens, points, segment_ids=segment_ids))
    changed_tokens = tokens.copy()
    changed_tokens[0, starts[0] : starts[0] + 7] = (
        changed_tokens[0, starts[0] : starts[0] + 7] + 1
    ) % vocab.VOCAB_SIZE
    changed_points = points.copy()
    changed_points[0, 0] += 0.5
    real = slice(0, vocab.VOCAB_SIZE)
    second = slice(starts[1], starts[1] + 8)
    for t, p in ((changed_tokens, points), (tokens, changed_points)):
        other = np.asarray(apply(params, t, p, segment_ids=segment_ids))
        np.testing.assert_allclose(other[0, second, real], base[0, second, real], atol=1e-6)
        assert np.abs(other[0, :7, real] - base[0, :7, real]).max() > 1e-3  # the first segment did change


@on_base_model
def test_packed_apply_refuses_bad_points_and_segment_ids(base_model):
    _, params, apply, _ = base_model
    tokens, points = random_inputs(1, 6)
    segment_ids = jnp.ones((1, 6), jnp.int32)
    with pytest.raises(ValueError, match=r"points \[B, S, P, 6\]"):
        apply(params, tokens, points, segment_ids=segment_ids)
    with pytest.raises(ValueError, match="tokens' shape"):
        apply(params, tokens, points[:, None], segment_ids=segment_ids[:, :3])
    with pytest.raises(ValueError, match=r"segment_ids must lie in \[0, 1\]"):
        apply(params, tokens, points[:, None], segment_ids=segment_ids * 2)


@on_base_model
def test_packed_apply_refuses_a_segment_that_starts_inside_a_pooling_group(base_model):
    _, params, apply, _ = base_model  # shortening [3]: segments must start at 0, 3, 6, ...
    tokens, points = random_inputs(2, 9)
    points = np.stack([points, points], axis=1)  # [B, 2 slots, P, 6]
    aligned = np.array([[1, 1, 1, 2, 2, 2, 2, 2, 0], [0, 0, 0, 1, 1, 1, 0, 0, 0]], np.int32)
    assert apply(params, tokens, points, segment_ids=aligned).shape[:2] == (2, 9)
    misaligned = aligned.copy()
    misaligned[1] = [0, 0, 0, 0, 1, 1, 1, 2, 2]  # row 1: segment 1 starts at 4 (and 2 at 7)
    with pytest.raises(
        ValueError, match="multiple of prod\\(shortening\\) = 3; segment 1 of row 1 starts at position 4"
    ):
        apply(params, tokens, points, segment_ids=misaligned)
    # Under an outer jit the ids are tracers: no value check (as for the token range).
    jitted = jax.jit(lambda s: apply(params, tokens, points, segment_ids=s))
    assert jitted(jnp.asarray(misaligned)).shape[:2] == (2, 9)


def test_build_gives_equal_configs_the_same_functions_and_snapshots_the_config():
    first = load_config(None, TINY_OVERRIDES).model
    second = load_config(None, TINY_OVERRIDES).model
    assert model_lib.build(first) is model_lib.build(second)
    fns = model_lib.build(first)
    first.width = 64  # editing the caller's config afterwards changes neither these functions ...
    assert fns.module.cfg.width == 32
    assert model_lib.build(first) is not fns  # ... nor what an equal-to-the-new-value config gets
