"""RMSNorm: root-mean-square normalisation in float32 with a learned per-feature scale."""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from sato_jax.model.projection import logical_param

Dtype = Any


class RMSNorm(nn.Module):
    """Root-mean-square norm over the last axis, in float32, with a learned scale ("embed")."""

    eps: float = 1e-6
    dtype: Dtype = jnp.float32
    param_dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        scale = logical_param(self, "scale", SCALE_INIT, (x.shape[-1],), ("embed",), self.param_dtype)
        return rms_norm(x, scale, self.eps, self.dtype)


SCALE_INIT = nn.initializers.ones


def rms_norm(x: jax.Array, scale: jax.Array, eps: float = 1e-6, dtype: Dtype = jnp.float32) -> jax.Array:
    """x [..., D] → [..., D] in ``dtype``: x / rms(x) · scale, computed in float32 (scale [D])."""
    x32 = x.astype(jnp.float32)
    y = x32 * jax.lax.rsqrt(jnp.mean(x32 * x32, axis=-1, keepdims=True) + eps)
    return (y * scale.astype(jnp.float32)).astype(dtype)
