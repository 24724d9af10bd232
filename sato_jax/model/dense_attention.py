"""Attention with materialised [T, S] scores and a hand-written VJP (the ``dense`` kernel).

Head-major [B, H, T, Dh] einsums; the backward pass reuses the saved probabilities
(FlashAttention's ``Σ dP·P = Σ dO·O`` identity). Fast for short sequences on XLA:CPU; its
[T, S] scores make it the memory bottleneck at the paper's 9K tokens (use ``blockwise``).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from sato_jax.model.attention_masks import score_mask


def _dense_probs(q: jax.Array, k: jax.Array, causal: bool, sliding_window: int | None) -> jax.Array:
    """Head-major q [B, H, T, Dh], k [B, H, S, Dh] → softmax probabilities [B, H, T, S] float32."""
    scores = jnp.einsum("bhtd,bhsd->bhts", q, k, preferred_element_type=jnp.float32)
    scores = scores * (q.shape[-1] ** -0.5)
    mask = score_mask(q.shape[2], k.shape[2], causal, sliding_window)
    if mask is None:
        return jax.nn.softmax(scores, axis=-1)
    probs = jax.nn.softmax(jnp.where(mask, scores, -jnp.inf), axis=-1)
    # A row that sees no key (NaN from the all −inf softmax): probabilities 0, so output and
    # gradients are 0 there, as in the blockwise kernel.
    return jnp.where(jnp.any(mask, axis=-1, keepdims=True), probs, 0.0)


def _dense_forward(q, k, v, causal, sliding_window):
    probs = _dense_probs(q, k, causal, sliding_window)
    return jnp.einsum("bhts,bhsd->bhtd", probs.astype(v.dtype), v), probs


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def _dense_attention_head_major(q, k, v, causal, sliding_window):
    return _dense_forward(q, k, v, causal, sliding_window)[0]


def _dense_attention_fwd(q, k, v, causal, sliding_window):
    out, probs = _dense_forward(q, k, v, causal, sliding_window)
    return out, (q, k, v, probs, out)


def _dense_attention_bwd(causal, sliding_window, residuals, d_out):
    # FlashAttention's identity: Σ_s dP·P = Σ_d dO·O, a reduction over Dh instead of over the keys.
    q, k, v, probs, out = residuals
    d_v = jnp.einsum("bhts,bhtd->bhsd", probs.astype(d_out.dtype), d_out)
    d_probs = jnp.einsum("bhtd,bhsd->bhts", d_out, v, preferred_element_type=jnp.float32)
    row_dot = jnp.sum(d_out.astype(jnp.float32) * out.astype(jnp.float32), axis=-1, keepdims=True)
    d_scores = (probs * (d_probs - row_dot) * (q.shape[-1] ** -0.5)).astype(q.dtype)
    d_q = jnp.einsum("bhts,bhsd->bhtd", d_scores, k)
    d_k = jnp.einsum("bhts,bhtd->bhsd", d_scores, q)
    return d_q.astype(q.dtype), d_k.astype(k.dtype), d_v.astype(v.dtype)


_dense_attention_head_major.defvjp(_dense_attention_fwd, _dense_attention_bwd)


def dense_attention(
    q: jax.Array, k: jax.Array, v: jax.Array, causal: bool = True, sliding_window: int | None = None
) -> jax.Array:
    """Attention with materialised scores: q [B, T, H, Dh], k, v [B, S, H, Dh] → [B, T, H, Dh].

    Causal keys are the queries' own positions (S == T); ``sliding_window`` W keeps keys
    p−W < s ≤ p. Computed head-major ([B, H, T, Dh], one contiguous matrix per head) with a
    hand-written VJP that reuses the saved probabilities: on XLA:CPU the small-config train
    step ran ~1.25× faster (interleaved in one process, README) than with
    ``jax.nn.dot_product_attention``'s XLA path, whose [B, T, H, Dh] batched matmuls and
    softmax-backward reductions over the keys are slow there. Softmax in float32.
    """
    swap = functools.partial(jnp.swapaxes, axis1=1, axis2=2)
    with jax.named_scope("dense_attention"):  # names the ops in the HLO (the compile plan reads it)
        out = _dense_attention_head_major(swap(q), swap(k), swap(v), causal, sliding_window)
    return swap(out).astype(q.dtype)
