"""The one attention mask rule, shared by every kernel (dense, blockwise, the cached path).

A key at position s is visible to a query at position p iff 0 ≤ s ≤ p and, with a sliding window
W, p − s < W (W keys including the query's own, the Gemma convention); s = −1 marks an empty
cache slot. Packed rows (several meshes per row, ``data.pack``) add segment ids: a key is visible
only to queries of its own segment.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def visible(
    q_pos: jax.Array,
    k_pos: jax.Array,
    sliding_window: int | None,
    q_seg: jax.Array | None = None,
    k_seg: jax.Array | None = None,
) -> jax.Array:
    """The one mask rule: key visible iff 0 ≤ k_pos ≤ q_pos and q_pos − k_pos < sliding_window
    and (with segment ids) q_seg == k_seg (all broadcast against each other; k_pos −1 = empty
    cache slot)."""
    mask = (k_pos >= 0) & (k_pos <= q_pos)
    if sliding_window is not None:
        mask = mask & (q_pos - k_pos < sliding_window)
    if q_seg is not None:
        mask = mask & (q_seg == k_seg)
    return mask


def score_mask(num_queries: int, num_keys: int, causal: bool, sliding_window: int | None):
    """[T, S] bool visibility of key s to query t (None = all visible)."""
    if not causal:
        return None
    return visible(jnp.arange(num_queries)[:, None], jnp.arange(num_keys)[None, :], sliding_window)
