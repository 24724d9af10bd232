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

import dataclasses
import functools
import math
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax.ad_checkpoint import checkpoint_name

from sato_jax.model.kv_cache import update_kv_cache
from sato_jax.model.projection import fan_in_init, logical_param, project, project_each
from sato_jax.model.rope import rope

Dtype = Any


IMPLEMENTATIONS = ("auto", "dense", "blockwise", "cudnn", "splash")
LEGACY_IMPLEMENTATIONS = {"xla": "dense"}  # names older configs / workdirs still carry


@dataclasses.dataclass(frozen=True)
class AttentionKernel:
    """Which kernel the full (training / prefill) pass uses, and its block sizes (hashable).

    ``impl``: "auto" | "dense" | "blockwise" | "cudnn" | "splash" (legacy "xla" = "dense");
    ``block_q`` / ``block_kv``: the blockwise kernel's query / key block lengths.
    """

    impl: str = "auto"
    block_q: int = 512
    block_kv: int = 1024


def as_kernel(implementation: AttentionKernel | str | None) -> AttentionKernel:
    """None → dense (the layers' default outside the model config); a name → default blocks."""
    if isinstance(implementation, AttentionKernel):
        return implementation
    return AttentionKernel("dense" if implementation is None else implementation)


def resolve_impl(impl: str, dtype: Any, backend: str | None = None) -> str:
    """The kernel "auto" / a legacy name stands for here: cuDNN on GPU for bf16/fp16 compute
    (else blockwise), Pallas splash attention on TPU, blockwise elsewhere (CPU)."""
    impl = LEGACY_IMPLEMENTATIONS.get(impl, impl)
    if impl not in IMPLEMENTATIONS:
        raise ValueError(f"unknown attention implementation {impl!r} (expected one of {IMPLEMENTATIONS})")
    if impl != "auto":
        return impl
    backend = backend or jax.default_backend()
    if backend in ("gpu", "cuda", "rocm"):
        return (
            "cudnn" if jnp.dtype(dtype) in (jnp.bfloat16, jnp.float16) and backend != "rocm" else "blockwise"
        )
    if backend == "tpu":
        return "splash"
    return "blockwise"


def attend(
    q: jax.Array,
    k: jax.Array,
    v: jax.Array,
    q_positions: jax.Array | None = None,
    k_positions: jax.Array | None = None,
    *,
    causal: bool = True,
    sliding_window: int | None = None,
    implementation: AttentionKernel | str | None = None,
) -> jax.Array:
    """Scaled dot-product attention.

    q: [B, T, H, Dh]; k, v: [B, S, H, Dh]; returns [B, T, H, Dh] in q's dtype (softmax in float32).
    Without positions and with ``causal`` the keys are the queries' own sequence (S == T)
    and the mask is the plain causal (optionally banded) one. With ``q_positions`` [B, T]
    and ``k_positions`` [B, S] (int32, −1 = empty slot) the mask is computed from positions:
    key visible iff 0 ≤ k_pos ≤ q_pos and q_pos − k_pos < sliding_window — the cached path.
    ``causal=False`` and no positions: full (cross / encoder) attention.

    ``implementation`` (an :class:`AttentionKernel` or its name; None = "dense"), position-free
    paths: "dense" runs :func:`dense_attention` (materialised [T, S] scores); "blockwise"
    :func:`blockwise_attention` (online softmax over key blocks, never more than
    [block_q, block_kv] scores per head); "cudnn" (GPU, bf16/fp16) ``jax.nn.dot_product_attention``'s
    fused kernel; "splash" the Pallas TPU splash kernel (interpret mode off TPU); "auto" picks
    (:func:`resolve_impl`). The position-masked path runs the blockwise kernel for T > 1 new
    tokens (the prefill) unless the kernel is "dense", and the materialised masked softmax for
    one-token steps ([1, S] scores).
    """
    kernel = as_kernel(implementation)
    impl = resolve_impl(kernel.impl, q.dtype)
    if q_positions is None and k_positions is None:
        if impl == "dense":
            return dense_attention(q, k, v, causal, sliding_window)
        if impl == "blockwise":
            return blockwise_attention(
                q,
                k,
                v,
                causal=causal,
                sliding_window=sliding_window,
                block_q=kernel.block_q,
                block_kv=kernel.block_kv,
            )
        if impl == "splash":
            return splash_attention(q, k, v, causal=causal, sliding_window=sliding_window)
        window = None if sliding_window is None else (int(sliding_window) - 1, 0)
        return jax.nn.dot_product_attention(
            q,
            k,
            v,
            is_causal=causal,
            local_window_size=window if causal else None,
            implementation=impl,
        ).astype(q.dtype)
    if q_positions is None or k_positions is None:
        raise ValueError("attend: give both q_positions and k_positions, or neither")
    if impl != "dense" and q.shape[1] > 1:
        return blockwise_attention(
            q,
            k,
            v,
            q_positions,
            k_positions,
            sliding_window=sliding_window,
            block_q=kernel.block_q,
            block_kv=kernel.block_kv,
        )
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


# --- blockwise (flash-style) attention ---------------------------------------------------------
#
# Head-major q [B, H, Tp, Dh], k, v [B, H, Sp, Dh], lengths padded to multiples of the blocks.
# Query block i runs an online softmax over its key blocks (a while loop: causal / banded
# masks skip the key blocks no query of block i sees); only O and the per-row log-sum-exp are
# saved, and the backward pass recomputes each [block_q, block_kv] score block.


@dataclasses.dataclass(frozen=True)
class _Blocking:
    """Static description of one blockwise call (the custom_vjp's non-differentiable argument)."""

    num_queries: int  # T before padding
    num_keys: int  # S before padding
    block_q: int
    block_kv: int
    causal: bool  # implicit positions 0..T−1 / 0..S−1 (no position arrays)
    sliding_window: int | None
    positional: bool  # masks from q / k position arrays (the cached prefill)

    @property
    def q_blocks(self) -> int:
        return -(-self.num_queries // self.block_q)

    @property
    def kv_blocks(self) -> int:
        return -(-self.num_keys // self.block_kv)

    def kv_range(self, i):
        """Key blocks [lo, hi) that query block i (traced) can see."""
        if not self.causal or self.positional:
            return 0, self.kv_blocks
        last_query = jnp.minimum((i + 1) * self.block_q, self.num_queries) - 1
        hi = jnp.minimum(last_query // self.block_kv + 1, self.kv_blocks)
        if self.sliding_window is None:
            return 0, hi
        return jnp.maximum(i * self.block_q - self.sliding_window + 1, 0) // self.block_kv, hi

    def mask(self, i, j, q_pos, k_pos):
        """Visibility [B or 1, 1, block_q, block_kv] of key block j to query block i (None = all)."""
        if self.positional:
            qp = jax.lax.dynamic_slice_in_dim(q_pos, i * self.block_q, self.block_q, axis=1)
            kp = jax.lax.dynamic_slice_in_dim(k_pos, j * self.block_kv, self.block_kv, axis=1)
            return _visible(qp[:, None, :, None], kp[:, None, None, :], self.sliding_window)
        kp = j * self.block_kv + jnp.arange(self.block_kv)
        if self.causal:
            qp = i * self.block_q + jnp.arange(self.block_q)
            return _visible(qp[:, None], kp[None, :], self.sliding_window)[None, None]
        if self.num_keys % self.block_kv:
            return jnp.broadcast_to(kp < self.num_keys, (self.block_q, self.block_kv))[None, None]
        return None


def _block(x, index, size):
    return jax.lax.dynamic_slice_in_dim(x, index * size, size, axis=2)


def _scores(blocking, qi, kj, i, j, q_pos, k_pos):
    """Scaled, masked float32 scores [B, H, block_q, block_kv] (masked entries −inf)."""
    s = jnp.einsum("bhqd,bhkd->bhqk", qi, kj, preferred_element_type=jnp.float32)
    s = s * (qi.shape[-1] ** -0.5)
    mask = blocking.mask(i, j, q_pos, k_pos)
    return s if mask is None else jnp.where(mask, s, -jnp.inf)


def _blockwise_forward(blocking: _Blocking, q, k, v, q_pos, k_pos):
    """→ out [B, H, Tp, Dh] (q's dtype), lse [B, H, Tp] float32 (+inf for rows that see no key)."""
    bq, bkv = blocking.block_q, blocking.block_kv
    batch, heads, _, head_dim = q.shape

    def q_block(i):
        qi = _block(q, i, bq)

        def kv_step(j, carry):
            o, m, denom = carry
            s = _scores(blocking, qi, _block(k, j, bkv), i, j, q_pos, k_pos)
            m_new = jnp.maximum(m, s.max(axis=-1))
            m_safe = jnp.where(jnp.isfinite(m_new), m_new, 0.0)
            p = jnp.exp(s - m_safe[..., None])
            correction = jnp.exp(m - m_safe)
            denom = denom * correction + p.sum(axis=-1)
            pv = jnp.einsum(
                "bhqk,bhkd->bhqd", p.astype(v.dtype), _block(v, j, bkv), preferred_element_type=jnp.float32
            )
            return o * correction[..., None] + pv, m_new, denom

        def step(j, carry):
            if not blocking.positional:
                return kv_step(j, carry)
            # Position masks (prefill): skip key blocks no query of this block sees.
            visible = jnp.any(blocking.mask(i, j, q_pos, k_pos))
            return jax.lax.cond(visible, kv_step, lambda j, c: c, j, carry)

        init = (
            jnp.zeros((batch, heads, bq, head_dim), jnp.float32),
            jnp.full((batch, heads, bq), -jnp.inf, jnp.float32),
            jnp.zeros((batch, heads, bq), jnp.float32),
        )
        lo, hi = blocking.kv_range(i)
        o, m, denom = jax.lax.fori_loop(lo, hi, step, init)
        seen = denom > 0
        out = jnp.where(seen[..., None], o / jnp.where(seen, denom, 1.0)[..., None], 0.0)
        lse = jnp.where(
            seen, jnp.where(jnp.isfinite(m), m, 0.0) + jnp.log(jnp.where(seen, denom, 1.0)), jnp.inf
        )
        return out.astype(q.dtype), lse

    out, lse = jax.lax.map(q_block, jnp.arange(blocking.q_blocks))  # [nq, B, H, bq, ...]
    out = jnp.moveaxis(out, 0, 2).reshape(batch, heads, blocking.q_blocks * bq, head_dim)
    lse = jnp.moveaxis(lse, 0, 2).reshape(batch, heads, blocking.q_blocks * bq)
    return out, lse


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _blockwise_head_major(blocking, q, k, v, q_pos, k_pos):
    return _blockwise_forward(blocking, q, k, v, q_pos, k_pos)[0]


def _blockwise_fwd(blocking, q, k, v, q_pos, k_pos):
    out, lse = _blockwise_forward(blocking, q, k, v, q_pos, k_pos)
    # Named for the remat policies: saving them spares the backward pass the forward kernel.
    out, lse = checkpoint_name(out, "attention_out"), checkpoint_name(lse, "attention_lse")
    return out, (q, k, v, q_pos, k_pos, out, lse)


def _blockwise_bwd(blocking, residuals, d_out):
    q, k, v, q_pos, k_pos, out, lse = residuals
    bq, bkv = blocking.block_q, blocking.block_kv
    scale = q.shape[-1] ** -0.5
    # FlashAttention's identity: Σ_s dP·P = Σ_d dO·O per query row.
    row_dot = jnp.sum(d_out.astype(jnp.float32) * out.astype(jnp.float32), axis=-1)

    def q_block(i, carry):
        d_q, d_k, d_v = carry
        qi, d_oi = _block(q, i, bq), _block(d_out, i, bq)
        lse_i = jax.lax.dynamic_slice_in_dim(lse, i * bq, bq, axis=2)[..., None]
        delta_i = jax.lax.dynamic_slice_in_dim(row_dot, i * bq, bq, axis=2)[..., None]

        def kv_step(j, inner):
            d_qi, d_k, d_v = inner
            kj, vj = _block(k, j, bkv), _block(v, j, bkv)
            p = jnp.exp(_scores(blocking, qi, kj, i, j, q_pos, k_pos) - lse_i)  # masked → 0
            d_vj = jnp.einsum(
                "bhqk,bhqd->bhkd", p.astype(d_oi.dtype), d_oi, preferred_element_type=jnp.float32
            )
            d_p = jnp.einsum("bhqd,bhkd->bhqk", d_oi, vj, preferred_element_type=jnp.float32)
            d_s = (p * (d_p - delta_i) * scale).astype(q.dtype)
            d_qi = d_qi + jnp.einsum("bhqk,bhkd->bhqd", d_s, kj, preferred_element_type=jnp.float32)
            d_kj = jnp.einsum("bhqk,bhqd->bhkd", d_s, qi, preferred_element_type=jnp.float32)
            d_k = jax.lax.dynamic_update_slice_in_dim(d_k, _block(d_k, j, bkv) + d_kj, j * bkv, axis=2)
            d_v = jax.lax.dynamic_update_slice_in_dim(d_v, _block(d_v, j, bkv) + d_vj, j * bkv, axis=2)
            return d_qi, d_k, d_v

        def step(j, inner):
            if not blocking.positional:
                return kv_step(j, inner)
            visible = jnp.any(blocking.mask(i, j, q_pos, k_pos))
            return jax.lax.cond(visible, kv_step, lambda j, c: c, j, inner)

        lo, hi = blocking.kv_range(i)
        d_qi = jnp.zeros(qi.shape, jnp.float32)
        d_qi, d_k, d_v = jax.lax.fori_loop(lo, hi, step, (d_qi, d_k, d_v))
        return jax.lax.dynamic_update_slice_in_dim(d_q, d_qi, i * bq, axis=2), d_k, d_v

    zeros = (
        jnp.zeros(q.shape, jnp.float32),
        jnp.zeros(k.shape, jnp.float32),
        jnp.zeros(v.shape, jnp.float32),
    )
    d_q, d_k, d_v = jax.lax.fori_loop(0, blocking.q_blocks, q_block, zeros)
    return d_q.astype(q.dtype), d_k.astype(k.dtype), d_v.astype(v.dtype), None, None


_blockwise_head_major.defvjp(_blockwise_fwd, _blockwise_bwd)


def blockwise_attention(
    q: jax.Array,
    k: jax.Array,
    v: jax.Array,
    q_positions: jax.Array | None = None,
    k_positions: jax.Array | None = None,
    *,
    causal: bool = True,
    sliding_window: int | None = None,
    block_q: int = 512,
    block_kv: int = 1024,
) -> jax.Array:
    """Attention without the [T, S] scores: q [B, T, H, Dh], k, v [B, S, H, Dh] → [B, T, H, Dh].

    Same masks as :func:`attend` (implicit causal / banded positions, or ``q_positions`` /
    ``k_positions`` with −1 = empty slot, or none for cross-attention). Online softmax over key
    blocks of ``block_kv`` inside a loop over query blocks of ``block_q`` (each clipped to the
    length when shorter); lengths that are not a multiple are padded and the padding masked.
    Causal / banded masks visit only the key blocks a query block sees; position masks skip
    fully-masked blocks with a ``lax.cond``. The ``custom_vjp`` saves O and the row
    log-sum-exp and recomputes the scores block by block (FlashAttention-2's backward).
    Softmax and accumulators in float32; peak scratch O(B·H·block_q·block_kv).
    """
    batch, num_queries, heads, _ = q.shape
    num_keys = k.shape[1]
    positional = q_positions is not None
    if positional != (k_positions is not None):
        raise ValueError("blockwise_attention: give both q_positions and k_positions, or neither")
    if causal and not positional and num_queries != num_keys:
        raise ValueError(f"causal attention without positions needs T == S, got {num_queries} != {num_keys}")
    bq, bkv = min(block_q, num_queries), min(block_kv, num_keys)
    blocking = _Blocking(num_queries, num_keys, bq, bkv, causal, sliding_window, positional)
    pad_q = blocking.q_blocks * bq - num_queries
    pad_k = blocking.kv_blocks * bkv - num_keys

    def head_major(x, pad):
        return jnp.pad(jnp.swapaxes(x, 1, 2), ((0, 0), (0, 0), (0, pad), (0, 0)))

    q_pos = k_pos = None
    if positional:
        q_pos = jnp.pad(
            jnp.broadcast_to(q_positions, (batch, num_queries)).astype(jnp.int32),
            ((0, 0), (0, pad_q)),
            constant_values=-1,
        )
        k_pos = jnp.pad(
            jnp.broadcast_to(k_positions, (batch, num_keys)).astype(jnp.int32),
            ((0, 0), (0, pad_k)),
            constant_values=-1,
        )
    out = _blockwise_head_major(
        blocking, head_major(q, pad_q), head_major(k, pad_k), head_major(v, pad_k), q_pos, k_pos
    )
    return jnp.swapaxes(out[:, :, :num_queries], 1, 2).astype(q.dtype)


# --- Pallas splash attention (TPU; interpret mode elsewhere) -------------------------------------


def splash_attention(
    q: jax.Array,
    k: jax.Array,
    v: jax.Array,
    *,
    causal: bool = True,
    sliding_window: int | None = None,
    interpret: bool | None = None,
    block: int = 512,
) -> jax.Array:
    """``jax.experimental.pallas.ops.tpu.splash_attention``: q [B, T, H, Dh], k, v [B, S, H, Dh].

    Causal (optionally banded: ``LocalMask`` with W−1 keys to the left) or full masks; lengths
    are padded to a multiple of 128 and padded keys excluded by segment ids. ``interpret``
    (default: not on a TPU) runs the kernel in the Pallas interpreter — for tests on CPU.
    """
    from jax.experimental.pallas.ops.tpu.splash_attention import splash_attention_kernel as sk
    from jax.experimental.pallas.ops.tpu.splash_attention import splash_attention_mask as sm

    if interpret is None:
        interpret = jax.default_backend() != "tpu"
    batch, num_queries, heads, head_dim = q.shape
    num_keys = k.shape[1]
    tq, tk = -(-num_queries // 128) * 128, -(-num_keys // 128) * 128
    if causal and sliding_window is not None:
        mask = sm.LocalMask((tq, tk), window_size=(int(sliding_window) - 1, 0), offset=0)
    elif causal:
        mask = sm.CausalMask((tq, tk))
    else:
        mask = sm.FullMask((tq, tk))
    bq, bkv = math.gcd(block, tq), math.gcd(block, tk)
    sizes = sk.BlockSizes(
        block_q=bq,
        block_kv=bkv,
        block_kv_compute=bkv,
        block_q_dkv=bq,
        block_kv_dkv=bkv,
        block_kv_dkv_compute=bkv,
        block_q_dq=bq,
        block_kv_dq=bkv,
    )
    mesh_spec = _head_major_spec(batch, heads)
    local_heads = heads // _spec_size(mesh_spec, 1)
    kernel = sk.make_splash_mha(
        sm.MultiHeadMask([mask] * local_heads),
        block_sizes=sizes,
        head_shards=1,
        q_seq_shards=1,
        interpret=interpret,
    )

    def head_major(x, length):
        return jnp.pad(jnp.swapaxes(x, 1, 2), ((0, 0), (0, 0), (0, length - x.shape[1]), (0, 0)))

    def local(qh, kh, vh):  # per shard: [B_local, H_local, T, Dh]
        if tk == num_keys and tq == num_queries:
            return jax.vmap(kernel)(qh, kh, vh)
        rows = qh.shape[0]
        segments = sk.SegmentIds(
            q=jnp.zeros((rows, tq), jnp.int32),
            kv=jnp.broadcast_to((jnp.arange(tk) >= num_keys).astype(jnp.int32), (rows, tk)),
        )
        return jax.vmap(kernel)(qh, kh, vh, segment_ids=segments)

    if mesh_spec is not None:
        # A Pallas call is opaque to the SPMD partitioner: run it per shard (batch over data × fsdp,
        # heads over tensor, as the logical-axis rules shard the activations).
        local = jax.shard_map(local, in_specs=(mesh_spec,) * 3, out_specs=mesh_spec, check_vma=False)
    qh = head_major(q * jnp.asarray(head_dim**-0.5, q.dtype), tq)
    out = local(qh, head_major(k, tk), head_major(v, tk))
    return jnp.swapaxes(out[:, :, :num_queries], 1, 2).astype(q.dtype)


def _spec_size(spec, dim: int) -> int:
    """Shards of dimension ``dim`` under PartitionSpec ``spec`` on the current mesh (1: none)."""
    if spec is None or spec[dim] is None:
        return 1
    mesh = jax.sharding.get_abstract_mesh()
    names = (spec[dim],) if isinstance(spec[dim], str) else spec[dim]
    return math.prod(mesh.shape[n] for n in names)


def _head_major_spec(batch: int, heads: int):
    """PartitionSpec of head-major [B, H, T, Dh] activations on the current mesh, or None (no mesh,
    one device). Mesh axes that do not divide their dimension are dropped (that one replicated)."""
    from jax.sharding import PartitionSpec

    from sato_jax.model.partitioning import LOGICAL_AXIS_RULES, _mesh_spec_for

    mesh = jax.sharding.get_abstract_mesh()
    if mesh is None or mesh.empty or mesh.size == 1:
        return None
    spec = _mesh_spec_for(PartitionSpec("batch", "heads", None, None), mesh, LOGICAL_AXIS_RULES)
    entries = list(spec)
    for dim, size in ((0, batch), (1, heads)):
        if size % _spec_size(PartitionSpec(*entries), dim):
            entries[dim] = None
    return PartitionSpec(*entries)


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
    attention_impl: AttentionKernel | str | None = None  # see attend(); None = "dense"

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
            implementation=self.attention_impl,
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
    attention_impl: AttentionKernel | str | None = None  # see attend(); None = "dense"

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
