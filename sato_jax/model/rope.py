"""Rotary position embedding (RoPE) of attention queries and keys by absolute position."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def rope(x: jax.Array, positions: jax.Array, theta: float) -> jax.Array:
    """Rotary position embedding (half-split convention).

    x: [B, T, H, Dh] (Dh even); positions: [B, T] int32 absolute positions.
    Returns x rotated, same shape and dtype; the angles are computed in float32.
    """
    half = x.shape[-1] // 2
    freq = theta ** (-jnp.arange(half, dtype=jnp.float32) / half)  # [Dh/2]
    angle = positions.astype(jnp.float32)[..., None, None, None] * freq  # [B, T, 1, 1, Dh/2]
    sin, cos = jnp.sin(angle), jnp.cos(angle)
    # Halves (x1, x2) as an axis of size 2: out = (x1·cos − x2·sin, x2·cos + x1·sin) is then one
    # element-wise expression over x and its flipped halves, no concatenate (slow on XLA:CPU).
    halves = x.astype(jnp.float32).reshape(*x.shape[:-1], 2, half)  # [B, T, H, 2, Dh/2]
    signed_sin = jnp.array([[-1.0], [1.0]], jnp.float32) * sin  # [B, T, 1, 2, Dh/2]
    out = halves * cos + jnp.flip(halves, axis=-2) * signed_sin
    return out.reshape(x.shape).astype(x.dtype)
