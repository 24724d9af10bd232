"""Attention: the masks, the kernels and the self- / cross-attention layers.

All layers keep parameters in ``param_dtype`` and compute in ``dtype``; softmax runs in float32.
Attention is written as pure pieces that the cached sampler calls with the same parameters:

* :meth:`SelfAttention.project_qkv` — x [B, T, D] + absolute positions [B, T] →
  q, k, v [B, T, H, Dh] (RoPE applied to q and k);
* :func:`attend` — q [B, T, H, Dh] against k, v [B, S, H, Dh] with query / key positions
  (causal, optional sliding window, key position −1 = empty cache slot);
* :meth:`SelfAttention.project_out` — [B, T, H, Dh] → [B, T, D].

Sliding window ``W``: a query at position p sees keys at positions p−W < s ≤ p (``W``
keys including itself, the Gemma convention). Kernels, each in its own module behind :func:`attend`:
``dense_attention`` (materialised scores, hand-written VJP), ``blockwise_attention`` (online
softmax over key blocks, recomputing VJP), ``splash_attention`` (Pallas) and
``jax.nn.dot_product_attention`` (cuDNN); the mask rule is :mod:`sato_jax.model.attention_masks`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from sato_jax.model.attention_masks import visible
from sato_jax.model.blockwise_attention import blockwise_attention
from sato_jax.model.dense_attention import dense_attention
from sato_jax.model.kv_cache import update_kv_cache
from sato_jax.model.platform import compile_platform
from sato_jax.model.projection import GROUP_KV, fan_in_init, logical_param, project, project_each
from sato_jax.model.rope import rope
from sato_jax.model.splash_attention import splash_attention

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
    """The kernel "auto" / a legacy name stands for on the devices the program is compiled for
    (``backend``, default: the current mesh's platform, :func:`compile_platform`): cuDNN on GPU for
    bf16/fp16 compute (else blockwise), Pallas splash attention on TPU, blockwise elsewhere (CPU)."""
    impl = LEGACY_IMPLEMENTATIONS.get(impl, impl)
    if impl not in IMPLEMENTATIONS:
        raise ValueError(f"unknown attention implementation {impl!r} (expected one of {IMPLEMENTATIONS})")
    if impl != "auto":
        return impl
    backend = backend or compile_platform()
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
    q_segments: jax.Array | None = None,
    k_segments: jax.Array | None = None,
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
    fused kernel; "splash" the Pallas TPU splash kernel (interpret mode unless compiled for a TPU
    mesh); "auto" picks
    (:func:`resolve_impl`). The position-masked path runs the blockwise kernel for T > 1 new
    tokens (the prefill) unless the kernel is "dense", and the materialised masked softmax for
    one-token steps ([1, S] scores).

    ``q_segments`` [B, T] / ``k_segments`` [B or 1, S] int32 (packed rows, ``data.pack``): a key is
    visible only to queries of its own segment, on top of the causal / window rule (``causal``
    without positions: positions 0..T−1; ``causal=False``: segments only). Segmented attention runs
    the position-masked path (blockwise unless the kernel is "dense"), except with splash, which
    takes the segment ids itself (packed training on TPU). One query without positions (the decode
    step's cross-attention) never runs splash: it would pad the query to 128 rows; the materialised
    softmax ([1, S] scores) runs instead. A query that sees no key
    (a segment without keys, a cache with none visible) gets 0 from every kernel, with zero
    gradient.
    """
    kernel = as_kernel(implementation)
    impl = resolve_impl(kernel.impl, q.dtype)
    if impl == "splash" and q.shape[1] == 1 and q_positions is None:
        impl = "dense"  # one query (the decode step's cross-attention): splash would pad it to 128 rows
    if q_segments is not None or k_segments is not None:
        if q_segments is None or k_segments is None:
            raise ValueError("attend: give both q_segments and k_segments, or neither")
        if q_positions is None and k_positions is None:
            if causal and q.shape[1] != k.shape[1]:
                raise ValueError(
                    f"causal attention without positions needs T == S, got {q.shape[1]} != {k.shape[1]}"
                )
            if impl == "splash":  # packed training rows on TPU: splash's own segment ids
                return splash_attention(
                    q,
                    k,
                    v,
                    causal=causal,
                    sliding_window=sliding_window,
                    q_segments=jnp.broadcast_to(q_segments, q.shape[:2]),
                    k_segments=jnp.broadcast_to(k_segments, (q.shape[0], k.shape[1])),
                )
            # Causal: the row's own positions. Not causal: all at 0, so only the segments mask.
            q_positions = jnp.arange(q.shape[1], dtype=jnp.int32)[None] * int(causal)
            k_positions = jnp.arange(k.shape[1], dtype=jnp.int32)[None] * int(causal)
        q_segments = jnp.broadcast_to(q_segments, q.shape[:2])
        k_segments = jnp.broadcast_to(k_segments, (q.shape[0], k.shape[1]))
        q_positions = jnp.broadcast_to(q_positions, q.shape[:2])
        k_positions = jnp.broadcast_to(k_positions, (q.shape[0], k.shape[1]))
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
            q_segments,
            k_segments,
            sliding_window=sliding_window,
            block_q=kernel.block_q,
            block_kv=kernel.block_kv,
        )
    segments = () if q_segments is None else (q_segments[:, None, :, None], k_segments[:, None, None, :])
    mask = visible(q_positions[:, None, :, None], k_positions[:, None, None, :], sliding_window, *segments)
    out = jax.nn.dot_product_attention(q, k, v, mask=mask)
    # A query that sees no key (its segment has none): 0, as every kernel gives, not the XLA
    # path's mean of all values (its masked scores are finite, so their softmax is uniform).
    seen = jnp.moveaxis(jnp.any(mask, axis=-1), 1, -1)[..., None]  # [B, 1, T] → [B, T, 1, 1]
    return jnp.where(seen, out, jnp.zeros((), out.dtype)).astype(q.dtype)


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
        segment_ids: jax.Array | None = None,
    ):
        """Full pass: x [B, T, D] → [B, T, D]; the rows are their own causal sequence 0..T−1
        (with ``segment_ids`` [B, T] int32: packed rows, each segment its own sequence).

        ``positions`` [B, T] int32 are the absolute positions used by RoPE. With ``cache``
        (from :func:`sato_jax.model.kv_cache.init_kv_cache`) the T new tokens are first written
        into the cache at ``positions`` and then attend to everything in it (position-masked);
        returns (y, new_cache).
        """
        q, k, v = self.project_qkv(x, positions)
        if cache is None:
            o = attend(
                q,
                k,
                v,
                causal=self.causal,
                sliding_window=sliding_window,
                implementation=self.attention_impl,
                q_segments=segment_ids,
                k_segments=segment_ids,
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
    head_groups: int = 1  # K/V of heads/head_groups heads at a time (grouped_cross_attention)

    def setup(self):
        head_dim = self.width // self.heads
        if self.heads % self.head_groups:
            raise ValueError(f"head_groups={self.head_groups} does not divide heads={self.heads}")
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

    def __call__(
        self,
        x: jax.Array,
        cond,
        segments: tuple[jax.Array, jax.Array] | None = None,
        cond_of=None,
    ) -> jax.Array:
        """x [B, T, D]; cond: tokens [B, M, Dc] or a precomputed (k, v) pair → [B, T, D].

        ``segments`` (packed rows): (query segment ids [B, T], condition-token segment ids [1, M])
        int32; a token attends only to its own mesh's condition tokens. ``cond_of`` (with
        ``head_groups`` > 1 only): a pure function making the tokens from ``cond`` [B, M, C]
        (the encoder's point projection and norm), applied inside each head group's step so
        that the [B, M, Dc] tokens are never held for the whole pass either.
        """
        q = project("btd,dhk->bthk", x.astype(self.dtype), self.q.astype(self.dtype))
        q_seg, k_seg = (None, None) if segments is None else segments
        attend_kw = dict(causal=False, implementation=self.attention_impl, q_segments=q_seg, k_segments=k_seg)
        if cond_of is not None and self.head_groups == 1:
            raise ValueError("CrossAttention: cond_of needs head_groups > 1")
        if self.head_groups > 1 and not isinstance(cond, tuple):
            kernel = self.kv.astype(self.dtype)
            o = grouped_cross_attention(q, cond, kernel, self.head_groups, cond_of, **attend_kw)
        else:
            k, v = cond if isinstance(cond, tuple) else self.project_kv(cond)
            o = attend(q, k.astype(q.dtype), v.astype(q.dtype), **attend_kw)
        return project("bthk,hkd->btd", o, self.out.astype(self.dtype))


def grouped_cross_attention(
    q: jax.Array, cond: jax.Array, kv_kernel: jax.Array, groups: int, cond_of=None, **attend_kw
) -> jax.Array:
    """Cross-attention whose keys / values are projected for H/groups heads at a time.

    q [B, T, H, Dh]; cond [B, S, Dc] (or [B, S, C] with ``cond_of``: [B, S, C] → [B, S, Dc], applied
    in every step); kv_kernel [2, Dc, H, Dh] → [B, T, H, Dh], equal to
    ``attend(q, *project_each(cond, kv_kernel), causal=False)``: heads are independent, so each
    group's attention is exact. One rematerialised ``lax.scan`` step per group: the forward and the
    backward hold the [B, S, H/groups, Dh] K/V (and their gradients) of one group, not of every
    head — at paper scale S is 81,920 points, where all heads' K/V were the step's largest buffers.
    Group g holds heads g, g + groups, g + 2·groups, … so a split of the heads over the "tensor"
    mesh axis stays a split of each group's heads.
    """
    batch, length, heads, head_dim = q.shape
    per_group = heads // groups
    q_groups = jnp.moveaxis(q.reshape(batch, length, per_group, groups, head_dim), 3, 0)
    kernels = jnp.moveaxis(kv_kernel.reshape(*kv_kernel.shape[:2], per_group, groups, head_dim), 3, 0)

    @jax.checkpoint
    def one_group(carry, group):
        q_group, kernel = group  # [B, T, H/groups, Dh], [2, Dc, H/groups, Dh]
        tokens = cond if cond_of is None else cond_of(cond)
        # K and V as two projections even on TPU: stacked over all points, one einsum made the
        # step's compile ~14 s longer (docs/tpu.md, compile time).
        k, v = project_each(
            "bmc,chk->bmhk", tokens.astype(kernel.dtype), kernel, stacked=False, name=GROUP_KV
        )
        return carry, attend(q_group, k.astype(q.dtype), v.astype(q.dtype), **attend_kw)

    _, out = jax.lax.scan(one_group, None, (q_groups, kernels))  # [groups, B, T, H/groups, Dh]
    return jnp.moveaxis(out, 0, 3).reshape(batch, length, heads, head_dim)
