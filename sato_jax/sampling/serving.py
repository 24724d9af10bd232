"""The parameters the cached sampler runs: the unrolled layout, matrices in the compute dtype.

Training keeps float32 parameters (``model.param_dtype``) and the model casts each matrix to
``model.compute_dtype`` where it uses it (``kernel.astype(dtype)`` before every projection, the
embedding table's rows after the lookup, the head before the logits). A decode step that is handed
the float32 parameters therefore reads 4 bytes per parameter per token and converts them on the
fly; handed the matrices already in bfloat16 it reads 2, and computes exactly the same numbers
(the cast it no longer does is the one it was doing). The one-dimensional parameters (RMSNorm's
scales, applied in float32) keep their dtype. ``python -m sato_jax.plan --program decode`` compiles
the step with these parameters, as ``sato_jax.generate`` runs it.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from sato_jax.model import layer_stacking
from sato_jax.model.hourglass import dtype_of


def _cast(leaf: Any, dtype) -> Any:
    """An array or ShapeDtypeStruct in ``dtype`` (abstract leaves keep their sharding)."""
    if isinstance(leaf, jax.ShapeDtypeStruct):
        return jax.ShapeDtypeStruct(leaf.shape, dtype, sharding=leaf.sharding)
    return leaf.astype(dtype)


def serving_params(params: Any, model_cfg: Any) -> Any:
    """``params`` (arrays or ShapeDtypeStructs, either ``model.scan_layers`` layout) as the sampler
    runs them: the unrolled layout, and every floating leaf of 2 or more dimensions (the
    projections, the embedding table, the head, the encoder's latents) in ``model_cfg.compute_dtype``
    where that is narrower than the leaf's dtype. Idempotent; with float32 compute it only changes
    the layout. The sampler's outputs are bit for bit those of the float32 parameters
    (``tests/test_sampling_serving.py``)."""
    params = layer_stacking.unrolled(params, model_cfg)
    compute = jnp.dtype(dtype_of(model_cfg.compute_dtype))

    def cast(leaf):
        dtype = jnp.dtype(leaf.dtype)
        narrower = jnp.issubdtype(dtype, jnp.floating) and compute.itemsize < dtype.itemsize
        return _cast(leaf, compute) if narrower and len(leaf.shape) >= 2 else leaf

    return jax.tree.map(cast, params)
