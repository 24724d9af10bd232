"""Attention: the masks, the kernels and the self- / cross-attention layers.

All layers keep parameters in ``param_dtype`` and compute in ``dtype``; softmax runs in float32.
Attention is written as pure pieces that the cached sampler calls with the same parameters:

* :meth:`SelfAttention.project_qkv` — x [B, T, D] + absolute positions [B, T] →
  q, k, v [B, T, H, Dh] (RoPE applied to q and k);
* :func:`attend` — q [B, T, H, Dh] against k, v [B, S, H, Dh] with query / key positions
  (causal, optional sliding window, key position −1 = empty cache slot);
* :meth:`SelfAttention.project_out` — [B, T, H, Dh] → [B, T, D].

Sliding window ``W``: a query at position p sees keys at positions p−W < s ≤ p (``W``
keys including itself, the Gemma convention). Kernels: :func:`dense_attention` (materialised
scores, hand-written VJP) or ``jax.nn.dot_product_attention`` (cuDNN, and the position-masked
cached path); further kernels belong here, behind :func:`attend`.
"""

from __future__ import annotations

import functools
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from sato_jax.model.kv_cache import update_kv_cache
from sato_jax.model.projection import fan_in_init, logical_param, project, project_each
from sato_jax.model.rope import rope

Dtype = Any


def attend(
    q: jax.Array,
    k: jax.Array,
    v: jax.Array,
    q_positions: jax.Array | None = None,
    k_positions: jax.Array | None = None,
    *,
    causal: bool = True,
    sliding_window: int | None = None,
    implementation: str | None = None,
) -> jax.Array:
    """Scaled dot-product attention.

    q: [B, T, H, Dh]; k, v: [B, S, H, Dh]; returns [B, T, H, Dh] in q's dtype (softmax in float32).
    Without positions and with ``causal`` the keys are the queries' own sequence (S == T)
    and the mask is the plain causal (optionally banded) one. With ``q_positions`` [B, T]
    and ``k_positions`` [B, S] (int32, −1 = empty slot) the mask is computed from positions:
    key visible iff 0 ≤ k_pos ≤ q_pos and q_pos − k_pos < sliding_window — the cached path.
    ``causal=False`` and no positions: full (cross / encoder) attention.
    Position-free paths: ``implementation`` "xla" / None runs :func:`dense_attention`; "cudnn"
    (GPU, bf16/fp16) runs ``jax.nn.dot_product_attention``'s fused kernel, which never
    materialises the [T, S] scores.
    """
    if q_positions is None and k_positions is None:
        if implementation in (None, "xla"):
            return dense_attention(q, k, v, causal, sliding_window)
        window = None if sliding_window is None else (int(sliding_window) - 1, 0)
        return jax.nn.dot_product_attention(
            q,
            k,
            v,
            is_causal=causal,
            local_window_size=window if causal else None,
            implementation=implementation,
        ).astype(q.dtype)
    if q_positions is None or k_positions is None:
        raise ValueError("attend: give both q_positions and k_positions, or neither")
    mask = _visible(q_positions[:, None, :, None], k_positions[:, None, None, :], sliding_window)
    return jax.nn.dot_product_attention(q, k, v, mask=mask).astype(q.dtype)


def _visible(q_pos: jax.Array, k_pos: jax.Array, sliding_window: int | None) -> jax.Array:
    """The one mask rule: key visible iff 0 ≤ k_pos ≤ q_pos and q_pos − k_pos < sliding_window
    (positions broadcast against each other; k_pos −1 = empty cache slot)."""
    mask = (k_pos >= 0) & (k_pos <= q_pos)
    if sliding_window is not None:
        mask = mask & (q_pos - k_pos < sliding_window)
    return mask


def _score_mask(num_queries: int, num_keys: int, causal: bool, sliding_window: int | None):
    """[T, S] bool visibility of key s to query t (None = all visible)."""
    if not causal:
        return None
    return _visible(jnp.arange(num_queries)[:, None], jnp.arange(num_keys)[None, :], sliding_window)


def _dense_probs(q: jax.Array, k: jax.Array, causal: bool, sliding_window: int | None) -> jax.Array:
    """Head-major q [B, H, T, Dh], k [B, H, S, Dh] → softmax probabilities [B, H, T, S] float32."""
    scores = jnp.einsum("bhtd,bhsd->bhts", q, k, preferred_element_type=jnp.float32)
    scores = scores * (q.shape[-1] ** -0.5)
    mask = _score_mask(q.shape[2], k.shape[2], causal, sliding_window)
    if mask is not None:
        scores = jnp.where(mask, scores, -jnp.inf)
    return jax.nn.softmax(scores, axis=-1)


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
    out = _dense_attention_head_major(swap(q), swap(k), swap(v), causal, sliding_window)
    return swap(out).astype(q.dtype)


def _stacked_head_kernels(module: nn.Module, name: str, count: int, in_width: int, head_dim: int):
    """``count`` input projections to heads, stacked: [count, in_width, H, Dh] (q/k/v or cross k/v)."""
    return logical_param(
        module,
        name,
        fan_in_init(1, (2, 3)),
        (count, in_width, module.heads, head_dim),
        (None, "embed", "heads", "kv"),
        module.param_dtype,
    )


def _output_kernel(module: nn.Module, head_dim: int):
    """The heads → width output projection ``out`` [H, Dh, D] ("heads", "kv", "embed")."""
    return logical_param(
        module,
        "out",
        fan_in_init((0, 1), 2),
        (module.heads, head_dim, module.width),
        ("heads", "kv", "embed"),
        module.param_dtype,
    )


class SelfAttention(nn.Module):
    """Multi-head self-attention with RoPE; causal (decoder) or bidirectional (encoder).

    Parameters: ``qkv`` [3, D, H, Dh] ("embed", "heads", "kv"), ``out`` [H, Dh, D].
    """

    width: int
    heads: int
    causal: bool = True
    use_rope: bool = True
    rope_theta: float = 10000.0
    dtype: Dtype = jnp.float32
    param_dtype: Dtype = jnp.float32
    attention_impl: str | None = None  # jax.nn.dot_product_attention implementation

    def setup(self):
        head_dim = self.width // self.heads
        self.qkv = _stacked_head_kernels(self, "qkv", 3, self.width, head_dim)
        self.out = _output_kernel(self, head_dim)

    def project_qkv(
        self, x: jax.Array, positions: jax.Array | None
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """x [B, T, D], positions [B, T] int32 (ignored without RoPE) → q, k, v [B, T, H, Dh]."""
        q, k, v = project_each("btd,dhk->bthk", x.astype(self.dtype), self.qkv.astype(self.dtype))
        if self.use_rope:
            q, k = rope(q, positions, self.rope_theta), rope(k, positions, self.rope_theta)
        return q, k, v

    def project_out(self, o: jax.Array) -> jax.Array:
        """o [B, T, H, Dh] → [B, T, D]."""
        return project("bthk,hkd->btd", o.astype(self.dtype), self.out.astype(self.dtype))

    def __call__(
        self,
        x: jax.Array,
        positions: jax.Array | None = None,
        *,
        sliding_window: int | None = None,
        cache: dict | None = None,
    ):
        """Full pass: x [B, T, D] → [B, T, D]; the rows are their own causal sequence 0..T−1.

        ``positions`` [B, T] int32 are the absolute positions used by RoPE. With ``cache``
        (from :func:`sato_jax.model.kv_cache.init_kv_cache`) the T new tokens are first written
        into the cache at ``positions`` and then attend to everything in it (position-masked);
        returns (y, new_cache).
        """
        q, k, v = self.project_qkv(x, positions)
        if cache is None:
            o = attend(
                q, k, v, causal=self.causal, sliding_window=sliding_window, implementation=self.attention_impl
            )
            return self.project_out(o)
        cache = update_kv_cache(cache, k, v, positions)
        o = attend(
            q,
            cache["k"].astype(q.dtype),
            cache["v"].astype(q.dtype),
            positions,
            cache["positions"],
            sliding_window=sliding_window,
        )
        return self.project_out(o), cache


class CrossAttention(nn.Module):
    """Multi-head attention from x [B, T, D] to condition tokens [B, M, Dc] (no mask, no RoPE).

    Parameters: ``q`` [D, H, Dh], ``kv`` [2, Dc, H, Dh], ``out`` [H, Dh, D].
    """

    width: int
    cond_width: int
    heads: int
    dtype: Dtype = jnp.float32
    param_dtype: Dtype = jnp.float32
    attention_impl: str | None = None  # jax.nn.dot_product_attention implementation

    def setup(self):
        head_dim = self.width // self.heads
        self.q = logical_param(
            self,
            "q",
            fan_in_init(0, (1, 2)),
            (self.width, self.heads, head_dim),
            ("embed", "heads", "kv"),
            self.param_dtype,
        )
        self.kv = _stacked_head_kernels(self, "kv", 2, self.cond_width, head_dim)
        self.out = _output_kernel(self, head_dim)

    def project_kv(self, cond: jax.Array) -> tuple[jax.Array, jax.Array]:
        """cond [B, M, Dc] → k, v [B, M, H, Dh]: computed once per sequence when sampling."""
        return project_each("bmc,chk->bmhk", cond.astype(self.dtype), self.kv.astype(self.dtype))

    def __call__(self, x: jax.Array, cond) -> jax.Array:
        """x [B, T, D]; cond: tokens [B, M, Dc] or a precomputed (k, v) pair → [B, T, D]."""
        k, v = cond if isinstance(cond, tuple) else self.project_kv(cond)
        q = project("btd,dhk->bthk", x.astype(self.dtype), self.q.astype(self.dtype))
        o = attend(q, k.astype(q.dtype), v.astype(q.dtype), causal=False, implementation=self.attention_impl)
        return project("bthk,hkd->btd", o, self.out.astype(self.dtype))
