"""The one tiny model of the tests that need "a tiny model" (not a test module).

Every test that only needs some small real model uses these overrides (and, through the
``tiny_model`` fixture of conftest.py, the same random parameters), so the programs they compile
are the same programs: compiled once per test run through the shared persistent cache, and once
per process through ``model.build``'s and the sampler's memos.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

TINY_MODEL = [
    "model.width=32",
    "model.heads=2",
    "model.mlp_ratio=2.0",
    "model.window=64",
    "model.encoder.width=32",
    "model.encoder.heads=2",
    "model.encoder.num_latents=8",
    "model.encoder.num_layers=0",
    "model.encoder.mlp_ratio=2.0",
]


def random_params(model_cfg, seed: int = 0, scale: float = 0.3):
    """Scaled-normal parameters of ``model_cfg`` (no init compile): a model whose logits vary."""
    import sato_jax.model as model_lib

    rng = np.random.default_rng(seed)
    shapes = model_lib.param_shapes(model_cfg)
    return jax.tree.map(lambda s: jnp.asarray(rng.normal(size=s.shape) * scale, s.dtype), shapes)
