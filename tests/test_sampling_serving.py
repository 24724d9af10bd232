"""The sampler's parameters: matrices in the compute dtype, outputs bit for bit the float32 ones."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from tiny_model import TINY_MODEL, random_params

from sato_jax.config import load_config
from sato_jax.model import layer_stacking
from sato_jax.sampling.cache import make_cache_spec
from sato_jax.sampling.decoder import CachedDecoder
from sato_jax.sampling.serving import serving_params
from sato_jax.tokenizer import vocab

BF16 = TINY_MODEL + ["model.compute_dtype=bfloat16", "model.levels=[1,1,1]", "model.shortening=[3]"]
FAST = {"xla_backend_optimization_level": 0}


def _cfg(overrides):
    return load_config(None, overrides)


def _dtypes(params) -> dict[str, str]:
    flat = jax.tree_util.tree_flatten_with_path(params)[0]
    return {jax.tree_util.keystr(path): str(jnp.dtype(leaf.dtype)) for path, leaf in flat}


def test_matrices_take_the_compute_dtype_and_norm_scales_stay_float32():
    cfg = _cfg(BF16).model
    params = random_params(cfg)
    served = serving_params(params, cfg)
    for (path, leaf), (_, orig) in zip(
        jax.tree_util.tree_flatten_with_path(served)[0], jax.tree_util.tree_flatten_with_path(params)[0]
    ):
        name = jax.tree_util.keystr(path)
        want = jnp.bfloat16 if orig.ndim >= 2 else jnp.float32
        assert leaf.dtype == want, name
        # the cast the model did at every use, done once: the same bfloat16 values
        np.testing.assert_array_equal(np.asarray(leaf), np.asarray(orig.astype(want)), err_msg=name)
    assert "bfloat16" in _dtypes(served).values() and any(
        n.endswith("['scale']") and d == "float32" for n, d in _dtypes(served).items()
    )
    assert _dtypes(serving_params(served, cfg)) == _dtypes(served)  # idempotent


def test_float32_compute_changes_only_the_layout():
    cfg = _cfg(TINY_MODEL + ["model.scan_layers=true"]).model
    params = random_params(cfg)
    served = serving_params(params, cfg)
    assert set(_dtypes(served).values()) == {"float32"}
    unrolled = layer_stacking.unrolled(params, cfg)
    assert jax.tree.structure(served) == jax.tree.structure(unrolled)


def test_cached_logits_from_the_served_params_equal_the_float32_params_bit_for_bit():
    """bfloat16 compute: prefill + every decode step's logits, teacher-forced over 14 tokens
    crossing the shortening's boundaries, are identical whether the decoder is handed the float32
    params (and casts each matrix where it uses it) or the served bfloat16 copy."""
    cfg = _cfg(BF16).model
    params = random_params(cfg)
    rng = np.random.default_rng(0)
    tokens = jnp.asarray(rng.integers(0, vocab.VOCAB_SIZE, (2, 14)), jnp.int32)
    points = jnp.asarray(rng.normal(size=(2, 16, 6)) * 0.3, jnp.float32)
    spec = make_cache_spec(cfg, 2, 14, sliding_window=None)
    decoder = CachedDecoder(cfg)

    def logits(p):
        run = jax.jit(decoder.forced_logits, static_argnames=("spec", "prompt_len"))
        compiled = run.lower(p, points, tokens, spec=spec, prompt_len=2).compile(FAST)
        return np.asarray(compiled(p, points, tokens)[0])

    full, served = logits(params), logits(serving_params(params, cfg))
    assert full.shape == (2, 13, cfg.vocab_size) and np.isfinite(full[..., : vocab.VOCAB_SIZE]).all()
    np.testing.assert_array_equal(served, full)


def test_the_plan_compiles_the_decode_step_with_the_served_dtypes():
    """``python -m sato_jax.plan --program decode`` lowers the step the sampler runs: its parameter
    arguments are the served bfloat16 matrices, not float32 ones."""
    from sato_jax.aot import programs
    from sato_jax.training.device_mesh import build_device_mesh

    cfg = _cfg(BF16 + ["data.num_points=64", "data.window=64"])
    mesh = build_device_mesh(cfg.mesh, devices=jax.devices()[:1])
    step = programs.lower_decode_steps(cfg, mesh, batch=1, max_positions=12)[0].lowered
    params_info = step.args_info[0][0]
    dtypes = {str(jnp.dtype(a.dtype)) for a in jax.tree.leaves(params_info)}
    assert dtypes == {"bfloat16", "float32"}
    ranks = {(len(a.shape) >= 2, str(jnp.dtype(a.dtype))) for a in jax.tree.leaves(params_info)}
    assert ranks == {(True, "bfloat16"), (False, "float32")}
