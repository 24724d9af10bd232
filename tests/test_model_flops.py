"""model/flops.py: the model-FLOPs count behind the MFU (training logs, the compile plan)."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp

from sato_jax.config import load_config
from sato_jax.model import flops
from sato_jax.model import model as sato_model
from sato_jax.model.config import EncoderConfig, ModelConfig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_causal_pairs_counts_the_visible_keys_of_each_query():
    assert flops.causal_pairs(4) == 1 + 2 + 3 + 4
    assert flops.causal_pairs(5, sliding_window=2) == 1 + 2 + 2 + 2 + 2
    assert flops.causal_pairs(3, sliding_window=8) == flops.causal_pairs(3)


def test_forward_count_matches_the_compiled_forward_of_a_small_dense_model():
    """XLA's own count of the compiled forward (dense attention computes every [T, S] score) is the
    model count with full-square attention plus a little element-wise work: a forgotten or doubled
    projection, level length or attention term moves it far outside that band."""
    cfg = ModelConfig(width=128, heads=4, levels=[1, 2, 1], shortening=[3], window=96, attention_impl="dense",
                      encoder=EncoderConfig(width=96, heads=4, num_latents=16, num_layers=1))  # fmt: skip
    window, points = 96, 256
    fns = sato_model.build(cfg)
    tokens = jax.ShapeDtypeStruct((1, window), jnp.int32)
    cloud = jax.ShapeDtypeStruct((1, points, 6), jnp.float32)
    params = jax.eval_shape(fns.init, jax.random.PRNGKey(0), tokens, cloud)
    compiled = jax.jit(lambda p, t, x: fns.apply(p, t, x)).lower(params, tokens, cloud).compile()
    xla_flops = compiled.cost_analysis()["flops"]
    ours = flops.forward_flops_per_example(cfg, window, points)
    # dense attention also computes the masked half of each causal [T, T] score matrix
    square = sum(
        n * 4 * cfg.width * (t * t - flops.causal_pairs(t)) for n, t in zip(cfg.levels, (96, 32, 96))
    )
    assert ours + square <= xla_flops <= 1.03 * (ours + square)  # measured: 0.9 % above


def test_training_step_is_three_forwards_per_window_of_the_batch():
    cfg = load_config(os.path.join(ROOT, "configs/tiny.yaml"))
    per_example = flops.forward_flops_per_example(cfg.model, cfg.data.window, cfg.data.num_points)
    assert flops.model_flops_per_step(cfg, 8) == 3 * 8 * per_example
    # the decoder's inner depth runs at a third of the length: fewer FLOPs than at full length
    flat = ModelConfig(width=64, heads=4, levels=[3], shortening=[], encoder=cfg.model.encoder)
    hourglass = flops.decoder_forward_flops(cfg.model, 512)["matmul"]
    assert hourglass < flops.decoder_forward_flops(flat, 512)["matmul"]
