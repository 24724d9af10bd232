"""Masked next-token cross-entropy over non-PAD targets (SPEC §5)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from sato_jax.tokenizer import vocab


def masked_cross_entropy_sum(
    logits: jax.Array, targets: jax.Array, loss_mask: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Summed cross-entropy and the number of counted targets.

    Args:
      logits: [B, L, V] (any float dtype; computed in float32).
      targets: [B, L] int32 token ids.
      loss_mask: [B, L] bool/int/float; a target counts when the mask is non-zero AND it is not PAD.

    Returns:
      ``(loss_sum, count)``, float32 scalars. The mean is ``loss_sum / max(count, 1)``; returning the
      sum lets gradient accumulation and data parallelism weight every token equally.
    """
    weights = (loss_mask != 0) & (targets != vocab.PAD)
    per_token = optax.softmax_cross_entropy_with_integer_labels(logits.astype(jnp.float32), targets)
    weights = weights.astype(jnp.float32)
    return jnp.sum(per_token * weights), jnp.sum(weights)
