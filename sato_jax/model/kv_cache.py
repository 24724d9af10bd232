"""Self-attention KV cache: a ring buffer of (k, v, position) slots, position −1 = empty.

:meth:`sato_jax.model.attention.SelfAttention.__call__` with ``cache=`` writes into it and
attends to it; the sampler (``sato_jax.sampling.cache``) allocates one per decoder block.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

Dtype = Any


def init_kv_cache(batch: int, cache_len: int, heads: int, head_dim: int, dtype: Dtype = jnp.float32) -> dict:
    """An empty self-attention cache: k, v [B, C, H, Dh] zeros, positions [B, C] int32 = −1."""
    return {
        "k": jnp.zeros((batch, cache_len, heads, head_dim), dtype),
        "v": jnp.zeros((batch, cache_len, heads, head_dim), dtype),
        "positions": jnp.full((batch, cache_len), -1, jnp.int32),
    }


def update_kv_cache(cache: dict, k: jax.Array, v: jax.Array, positions: jax.Array) -> dict:
    """Write T new entries into a ring-buffer cache at slots ``positions % C``.

    k, v: [B, T, H, Dh]; positions: [B, T] int32. Exact for attention when T ≤ C and the
    sliding window W satisfies W + T − 1 ≤ C (no entry a new query still needs is overwritten).
    """
    cache_len = cache["k"].shape[1]
    slots = positions % cache_len  # [B, T]
    rows = jnp.arange(k.shape[0])[:, None]
    return {
        "k": cache["k"].at[rows, slots].set(k.astype(cache["k"].dtype)),
        "v": cache["v"].at[rows, slots].set(v.astype(cache["v"].dtype)),
        "positions": cache["positions"].at[rows, slots].set(positions.astype(jnp.int32)),
    }
