"""Fast stand-in parameters for tests: no XLA compile of the initializers.

Compiling ``init`` costs seconds on a CPU (every random initializer is its own
threefry + transform graph). Properties such as causality or cached == full hold for
ANY parameters, so tests that only need *some* well-scaled parameters use
:func:`quick_params`: the exact shapes/dtypes of ``init`` (via ``jax.eval_shape``) filled
from a seeded NumPy generator.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from sato_jax.model.config import ModelConfig
from sato_jax.model.model import param_shapes


def _fan_in(path: tuple, shape: tuple[int, ...]) -> int:
    """Input size of a parameter, from its name (see the layer modules for the layouts)."""
    keys = [getattr(k, "key", str(k)) for k in path]
    name, parent = keys[-1], keys[-2] if len(keys) > 1 else ""
    if name in ("embed", "latents"):
        return 1
    if name in ("qkv", "kv", "wi"):  # [n, D_in, ...]
        return shape[1]
    if name == "out" or (name == "kernel" and parent.startswith("shorten")):  # [H, Dh, D] / [k, D, D]
        return shape[0] * shape[1]
    return shape[0]  # q, wo, head, point_proj, upsample: [D_in, ...]


def quick_params(cfg: ModelConfig, seed: int = 0) -> Any:
    """Params pytree like ``init``'s (same shapes and dtypes); norm scales 1, others N(0, 1/fan_in)."""
    rng = np.random.default_rng(seed)

    def fill(path, leaf):
        if leaf.ndim == 1:  # RMSNorm scales
            return jnp.ones(leaf.shape, leaf.dtype)
        values = rng.standard_normal(leaf.shape, dtype=np.float32) / np.sqrt(_fan_in(path, leaf.shape))
        return jnp.asarray(values, leaf.dtype)

    return jax.tree_util.tree_map_with_path(fill, param_shapes(cfg))
