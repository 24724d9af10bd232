"""Blockwise ("flash-style") attention in plain JAX with a recomputing custom VJP (``blockwise``).

Never materialises a full [T, S] score matrix: query blocks run an online softmax over their key
blocks, only O and the per-row log-sum-exp are saved, and the backward pass recomputes each
[block_q, block_kv] score block. Masks come from :mod:`sato_jax.model.attention_masks`.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from jax.ad_checkpoint import checkpoint_name

from sato_jax.model.attention_masks import visible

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
    positional: bool  # masks from q / k position arrays (the cached prefill, packed rows)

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

    def mask(self, i, j, q_pos, k_pos, q_seg, k_seg):
        """Visibility [B or 1, 1, block_q, block_kv] of key block j to query block i (None = all)."""
        if self.positional:
            qp = jax.lax.dynamic_slice_in_dim(q_pos, i * self.block_q, self.block_q, axis=1)
            kp = jax.lax.dynamic_slice_in_dim(k_pos, j * self.block_kv, self.block_kv, axis=1)
            if q_seg is None:
                return visible(qp[:, None, :, None], kp[:, None, None, :], self.sliding_window)
            qs = jax.lax.dynamic_slice_in_dim(q_seg, i * self.block_q, self.block_q, axis=1)
            ks = jax.lax.dynamic_slice_in_dim(k_seg, j * self.block_kv, self.block_kv, axis=1)
            return visible(
                qp[:, None, :, None],
                kp[:, None, None, :],
                self.sliding_window,
                qs[:, None, :, None],
                ks[:, None, None, :],
            )
        kp = j * self.block_kv + jnp.arange(self.block_kv)
        if self.causal:
            qp = i * self.block_q + jnp.arange(self.block_q)
            return visible(qp[:, None], kp[None, :], self.sliding_window)[None, None]
        if self.num_keys % self.block_kv:
            return jnp.broadcast_to(kp < self.num_keys, (self.block_q, self.block_kv))[None, None]
        return None


def _block(x, index, size):
    return jax.lax.dynamic_slice_in_dim(x, index * size, size, axis=2)


def _scores(blocking, qi, kj, i, j, q_pos, k_pos, q_seg, k_seg):
    """Scaled, masked float32 scores [B, H, block_q, block_kv] (masked entries −inf)."""
    s = jnp.einsum("bhqd,bhkd->bhqk", qi, kj, preferred_element_type=jnp.float32)
    s = s * (qi.shape[-1] ** -0.5)
    mask = blocking.mask(i, j, q_pos, k_pos, q_seg, k_seg)
    return s if mask is None else jnp.where(mask, s, -jnp.inf)


def _blockwise_forward(blocking: _Blocking, q, k, v, q_pos, k_pos, q_seg, k_seg):
    """→ out [B, H, Tp, Dh] (q's dtype), lse [B, H, Tp] float32 (+inf for rows that see no key)."""
    bq, bkv = blocking.block_q, blocking.block_kv
    batch, heads, _, head_dim = q.shape

    def q_block(i):
        qi = _block(q, i, bq)

        def kv_step(j, carry):
            o, m, denom = carry
            s = _scores(blocking, qi, _block(k, j, bkv), i, j, q_pos, k_pos, q_seg, k_seg)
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
            visible = jnp.any(blocking.mask(i, j, q_pos, k_pos, q_seg, k_seg))
            return jax.lax.cond(visible, kv_step, lambda j, c: c, j, carry)

        init = (
            jnp.zeros((batch, heads, bq, head_dim), jnp.float32),
            jnp.full((batch, heads, bq), -jnp.inf, jnp.float32),
            jnp.zeros((batch, heads, bq), jnp.float32),
        )
        lo, hi = blocking.kv_range(i)
        o, m, denom = jax.lax.fori_loop(lo, hi, step, init)
        seen = denom != 0  # not `> 0`: a NaN denominator (NaN inputs) must give NaN, never a silent 0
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
def _blockwise_head_major(blocking, q, k, v, q_pos, k_pos, q_seg, k_seg):
    return _blockwise_forward(blocking, q, k, v, q_pos, k_pos, q_seg, k_seg)[0]


def _blockwise_fwd(blocking, q, k, v, q_pos, k_pos, q_seg, k_seg):
    out, lse = _blockwise_forward(blocking, q, k, v, q_pos, k_pos, q_seg, k_seg)
    # Named for the remat policies: saving them spares the backward pass the forward kernel.
    out, lse = checkpoint_name(out, "attention_out"), checkpoint_name(lse, "attention_lse")
    return out, (q, k, v, q_pos, k_pos, q_seg, k_seg, out, lse)


def _blockwise_bwd(blocking, residuals, d_out):
    q, k, v, q_pos, k_pos, q_seg, k_seg, out, lse = residuals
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
            p = jnp.exp(_scores(blocking, qi, kj, i, j, q_pos, k_pos, q_seg, k_seg) - lse_i)  # masked → 0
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
            visible = jnp.any(blocking.mask(i, j, q_pos, k_pos, q_seg, k_seg))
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
    return d_q.astype(q.dtype), d_k.astype(k.dtype), d_v.astype(v.dtype), None, None, None, None


_blockwise_head_major.defvjp(_blockwise_fwd, _blockwise_bwd)


def blockwise_attention(
    q: jax.Array,
    k: jax.Array,
    v: jax.Array,
    q_positions: jax.Array | None = None,
    k_positions: jax.Array | None = None,
    q_segments: jax.Array | None = None,
    k_segments: jax.Array | None = None,
    *,
    causal: bool = True,
    sliding_window: int | None = None,
    block_q: int = 512,
    block_kv: int = 1024,
) -> jax.Array:
    """Attention without the [T, S] scores: q [B, T, H, Dh], k, v [B, S, H, Dh] → [B, T, H, Dh].

    Same masks as :func:`attend` (implicit causal / banded positions, or ``q_positions`` /
    ``k_positions`` with −1 = empty slot, or none for cross-attention; ``q_segments`` [B, T] /
    ``k_segments`` [B, S] int32 with positions: packed rows, keys of other segments hidden). Online softmax over key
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
    if (q_segments is None) != (k_segments is None) or (q_segments is not None and not positional):
        raise ValueError(
            "blockwise_attention: segment ids need both q_segments and k_segments, and positions"
        )
    if causal and not positional and num_queries != num_keys:
        raise ValueError(f"causal attention without positions needs T == S, got {num_queries} != {num_keys}")
    bq, bkv = min(block_q, num_queries), min(block_kv, num_keys)
    blocking = _Blocking(num_queries, num_keys, bq, bkv, causal, sliding_window, positional)
    pad_q = blocking.q_blocks * bq - num_queries
    pad_k = blocking.kv_blocks * bkv - num_keys

    def head_major(x, pad):
        return jnp.pad(jnp.swapaxes(x, 1, 2), ((0, 0), (0, 0), (0, pad), (0, 0)))

    def padded_ids(ids, length, pad):  # positions / segment ids [B, length] int32, −1 past the end
        if ids is None:
            return None
        ids = jnp.broadcast_to(ids, (batch, length)).astype(jnp.int32)
        return jnp.pad(ids, ((0, 0), (0, pad)), constant_values=-1)

    # Padding queries / keys get position and segment −1: they match nothing real.
    q_pos, k_pos = padded_ids(q_positions, num_queries, pad_q), padded_ids(k_positions, num_keys, pad_k)
    q_seg, k_seg = padded_ids(q_segments, num_queries, pad_q), padded_ids(k_segments, num_keys, pad_k)
    # The scope names the kernel's ops in the HLO metadata: the compile plan reads which kernel ran.
    with jax.named_scope("blockwise_attention"):
        out = _blockwise_head_major(
            blocking,
            head_major(q, pad_q),
            head_major(k, pad_k),
            head_major(v, pad_k),
            q_pos,
            k_pos,
            q_seg,
            k_seg,
        )
    return jnp.swapaxes(out[:, :, :num_queries], 1, 2).astype(q.dtype)
