"""Cached decoding (prefill + static-schedule steps) equals the full forward at every position."""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tiny_model import TINY_MODEL

import sato_jax.model as model_lib
from sato_jax.config import load_config
from sato_jax.sampling.cache import cache_nbytes, make_cache_spec, trained_windows
from sato_jax.sampling.decoder import CachedDecoder
from sato_jax.tokenizer import vocab

# fp32 on CPU: the cached path sums in a different order (per-token matmuls, masked cache slots);
# observed max |diff| ~3e-6 on logits of magnitude ~5.
ATOL = 2e-5
TINY = TINY_MODEL


def tiny_model(shortening, window=512):
    levels = [1] * (2 * len(shortening) + 1)
    return load_config(
        None,
        TINY + [f"model.levels={levels}", f"model.shortening={list(shortening)}", f"model.window={window}"],
    ).model


FAST_COMPILE = {"xla_backend_optimization_level": 0}  # tests: compile time dominates, not run time


def setup_model(cfg, batch, length, seed=0):
    """Random params (scaled normals; no init compile), tokens [B, L] and points [B, 16, 6]."""
    rng = np.random.default_rng(seed)
    shapes = model_lib.param_shapes(cfg)
    params = jax.tree.map(lambda s: jnp.asarray(rng.normal(size=s.shape) * 0.3, s.dtype), shapes)
    tokens = jnp.asarray(rng.integers(0, vocab.VOCAB_SIZE, (batch, length)), jnp.int32)
    points = jnp.asarray(rng.normal(size=(batch, 16, 6)) * 0.3, jnp.float32)
    return model_lib.build(cfg), params, tokens, points


def compiled(fn, *args, **static):
    return jax.jit(fn, static_argnames=tuple(static)).lower(*args, **static).compile(FAST_COMPILE)


def full_logits(fns, params, tokens, points, window=None):
    run = compiled(
        lambda p, t, x, sliding_window: fns.apply(p, t, x, sliding_window=sliding_window),
        params,
        tokens,
        points,
        sliding_window=window,
    )
    return run(params, tokens, points)


def cached_logits(cfg, params, points, tokens, spec, prompt_len):
    dec = CachedDecoder(cfg)
    run = compiled(dec.forced_logits, params, points, tokens, spec=spec, prompt_len=prompt_len)
    return run(params, points, tokens)


def max_real_diff(a, b):
    return float(jnp.max(jnp.abs(a[..., : vocab.VOCAB_SIZE] - b[..., : vocab.VOCAB_SIZE])))


@pytest.mark.parametrize(
    "shortening, length, prompt_len",
    [([3], 21, 2), ([2, 3], 23, 5)],
    ids=["depth1-k3", "depth2-k2x3"],
)
def test_cached_logits_equal_full_forward_at_every_position(shortening, length, prompt_len):
    cfg = tiny_model(shortening)
    fns, params, tokens, points = setup_model(cfg, 2, length)
    spec = make_cache_spec(cfg, 2, length, sliding_window=None)
    got, cache = cached_logits(cfg, params, points, tokens, spec, prompt_len)
    # Positions prompt_len−1 .. L−1 cross every shortening boundary (multiples of each prod(k)),
    # starting from a prompt that ends inside a group (the prefill leaves a partial pool buffer).
    # L − prompt_len − 1 is a multiple of prod(k): one head step, then whole super-steps, no tail
    # (each head / tail step is one more unrolled decode step to compile).
    assert got.shape == (2, length - prompt_len + 1, cfg.vocab_size)
    assert length - prompt_len > 2 * math.prod(shortening) and prompt_len % math.prod(shortening)
    assert max_real_diff(got, full_logits(fns, params, tokens, points)[:, prompt_len - 1 :]) < ATOL
    assert int(cache["position"]) == length
    assert bool(jnp.all(jnp.isneginf(got[..., vocab.VOCAB_SIZE :])))  # padded ids never sampled


def test_depth3_ring_buffer_past_the_window_equals_full_forward_with_sliding_window():
    window, length, prompt_len = 3, 40, 15
    cfg = tiny_model([2, 2, 2], window=window)
    # Depth 3 (stride 8) sees 5 tokens > window; the prompt (15) is longer than the window at
    # depths 0, 1 and 2, so the prefill keeps only the newest entries of its ring. One head step
    # (position 15), then three whole super-steps of 8, no tail: few unrolled steps to compile.
    fns, params, tokens, points = setup_model(cfg, 2, length, seed=1)
    spec = make_cache_spec(cfg, 2, length, sliding_window=window)  # an int: that many at every depth
    assert spec.lengths == (window,) * 4
    got, cache = cached_logits(cfg, params, points, tokens, spec, prompt_len)
    windowed = full_logits(fns, params, tokens, points, window)[:, prompt_len - 1 :]
    assert max_real_diff(got, windowed) < ATOL
    unwindowed = full_logits(fns, params, tokens, points)[:, prompt_len - 1 :]
    assert max_real_diff(windowed, unwindowed) > 1e-3  # the window really matters here
    assert cache["kv"][3][0]["k"].shape[1] == window


def test_cache_size_is_independent_of_output_length_past_the_window():
    cfg = tiny_model([3, 3], window=64)
    short = make_cache_spec(cfg, 2, 100, sliding_window=64)
    long = make_cache_spec(cfg, 2, 40_000, sliding_window=64)
    assert short.lengths == (64, 34, 12)  # below the window: only the positions needed
    assert long.lengths == (64, 64, 64)
    assert make_cache_spec(cfg, 2, 40_000).lengths == (64, 22, 8)  # default: the training windows
    assert make_cache_spec(cfg, 2, 40_000, sliding_window=None).lengths == (40_000, 13_334, 4_445)
    assert make_cache_spec(cfg, 1, 1000, sliding_window=[100, 20, 5]).lengths == (100, 20, 5)
    params = model_lib.param_shapes(cfg)
    points = jax.ShapeDtypeStruct((2, 16, 6), jnp.float32)
    dec = CachedDecoder(cfg)
    sizes = [
        cache_nbytes(
            jax.eval_shape(functools.partial(dec.start, spec=make_cache_spec(cfg, 2, n)), params, points)
        )
        for n in (40_000, 90_000)
    ]
    assert sizes[0] == sizes[1] > 0


def test_bad_cache_requests_name_the_bad_value():
    cfg = tiny_model([3])
    with pytest.raises(ValueError, match="batch"):
        make_cache_spec(cfg, 0, 10)
    with pytest.raises(ValueError, match="max_positions"):
        make_cache_spec(cfg, 1, 0)
    with pytest.raises(ValueError, match="sliding_window"):
        make_cache_spec(cfg, 1, 10, sliding_window=[4])
    with pytest.raises(ValueError, match="prompt"):
        dec = CachedDecoder(cfg)
        spec = make_cache_spec(cfg, 1, 4)
        dec.prefill({}, {}, jnp.zeros((1, 5), jnp.int32), spec)


def test_default_windows_are_what_each_depth_saw_in_training():
    # small.yaml's shape: W = 4096, k = (3, 3) → ceil(4096 / 3) = 1366, ceil(4096 / 9) = 456.
    small = load_config("configs/small.yaml").model
    spec = make_cache_spec(small, 1, 100_000)
    assert spec.windows == spec.lengths == (4096, 1366, 456) == trained_windows((3, 3), 4096)
    assert make_cache_spec(tiny_model([2, 3], window=13), 2, 50).windows == (13, 7, 3)
    assert make_cache_spec(tiny_model([2, 3], window=13), 2, 50, sliding_window="model").windows == (13, 7, 3)
    with pytest.raises(ValueError, match="sliding_window"):
        make_cache_spec(small, 1, 10, sliding_window="train")


def test_training_windows_lose_nothing_on_a_training_length_sequence():
    # On W tokens (a training example, full causal) the per-depth windows ceil(W / P_d) give the very
    # same logits: no real query of any depth ever attended further back. One token less at the
    # innermost depth changes them, so these are the exact per-depth training contexts.
    window = 13  # not a multiple of prod(k) = 6: the hourglass pads to 18 in training
    cfg = tiny_model([2, 3], window=window)
    fns, params, tokens, points = setup_model(cfg, 2, window, seed=2)
    windows = trained_windows(cfg.shortening, window)
    full = full_logits(fns, params, tokens, points)
    assert max_real_diff(full_logits(fns, params, tokens, points, windows), full) < 1e-6
    smaller = windows[:-1] + (windows[-1] - 1,)
    assert max_real_diff(full_logits(fns, params, tokens, points, smaller), full) > 1e-4


def test_cached_sampler_matches_the_per_depth_window_forward_past_three_windows():
    # Default spec (the training windows (16, 8, 4)), 3.5 windows of tokens through the ring buffers
    # from a prompt longer than the depth-2 window: every cached logit equals the full forward with
    # the same per-depth windows, also at the positions past 3 × window.
    window, prompt_len = 16, 7
    length = 3 * window + window // 2
    cfg = tiny_model([2, 2], window=window)
    fns, params, tokens, points = setup_model(cfg, 2, length, seed=3)
    spec = make_cache_spec(cfg, 2, length)
    assert spec.windows == spec.lengths == (16, 8, 4)
    got, cache = cached_logits(cfg, params, points, tokens, spec, prompt_len)
    windowed = full_logits(fns, params, tokens, points, spec.windows)[:, prompt_len - 1 :]
    past = 3 * window - (prompt_len - 1)  # index of outer position 3 × window
    assert got.shape[1] == length - prompt_len + 1 and got[:, past:].shape[1] == window // 2
    assert max_real_diff(got, windowed) < ATOL
    assert max_real_diff(got[:, past:], windowed[:, past:]) < ATOL
    unwindowed = full_logits(fns, params, tokens, points)[:, prompt_len - 1 :]
    assert max_real_diff(windowed[:, past:], unwindowed[:, past:]) > 1e-3  # the windows matter there
    assert [cache["kv"][i][0]["k"].shape[1] for i in range(5)] == [16, 8, 4, 8, 16]
    assert int(cache["position"]) == length
