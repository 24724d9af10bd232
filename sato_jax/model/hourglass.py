"""Hourglass decoder (Nawrot et al. 2021; Meshtron): causal blocks at shrinking lengths.

``levels = [n_0, ..., n_2s]`` blocks per level, ``shortening = [k_1, ..., k_s]``. Level i
(0 ≤ i ≤ 2s) runs at *depth* ``d = min(i, 2s − i)``, i.e. at length ``L / (k_1···k_d)``.
Parameter names: ``level{i}_block{j}`` (DecoderBlock), ``shorten{d}`` / ``upsample{d}``
between depth d and d+1, ``embed``, ``final_norm``, ``head``. With ``model.scan_layers`` the
blocks of level i are one ``nn.scan`` named ``level{i}_blocks`` whose parameters are the
DecoderBlock's stacked on a leading "layers" axis of size n_i (``model/layer_stacking.py``
converts between the layouts; the cached sampler runs the unrolled one).

Forward at depth d (x: [B, L_d, D], L_d a multiple of k = k_{d+1}):

1. the ``n_d`` blocks of level d (positions 0..L_d−1 of this depth, for RoPE);
2. **shorten**: shift right by k−1 (zeros in front), group k consecutive tokens and
   project the concatenation (``Shorten.pool``): inner token j (0-based) is
   ``pool(x[jk−k+1], ..., x[jk])`` (entries with negative index are zero). So inner token j
   depends on outer positions ≤ jk and is complete as soon as outer token jk is known;
3. the inner depth d+1 (recursively), giving y [B, L_d/k, D];
4. **upsample**: ``Upsample.expand`` projects y_j to k vectors u_{j,0..k−1}; outer position
   ``t = jk + r`` (0 ≤ r < k) gets ``x[t] += u_{j,r}`` with ``j = t // k``. Since y_j only
   sees outer positions ≤ jk ≤ t, causality is exact without a further shift;
5. the ``n_{2s−d}`` blocks of level 2s−d.

Step-by-step (sampling) schedule that reproduces this exactly: at depth d keep the last
k−1 activations after step 1; when outer position t with t % k == 0 arrives, pool
[x[t−k+1..t]] into inner token j = t/k, run the inner depth on that ONE token (its own
caches, inner position j), expand it into k vectors and keep them; outer positions
t..t+k−1 add vector t − jk. Every depth attends within its own positions; the sliding
window counts tokens of that depth.

The depth recursion (steps 1-5) is written once, :func:`walk_depths`; a :class:`DepthPass`
supplies what differs between passes — how a level's blocks run, how the inner tokens are
pooled and how the inner output is added back, and what it keeps per depth: :class:`FullPass`
here (the training forward), the cached prefill and one-token step in
``sato_jax.sampling.decoder`` (there ``shorten`` returns None at the phases where no inner
token completes, and the walk then skips the inner depths).

Any input length L ≥ 1 is padded at the end (with PAD) to a multiple of k_1···k_s and
the logits are cropped back to L; end padding cannot affect earlier positions.

Packed rows (training with ``data.pack``): ``segment_ids`` [B, L] give each token its mesh
(0 = row padding). Every segment starts at a multiple of k_1···k_s, so pooling groups and
upsampled positions never straddle two meshes, except the k−1 entries the shift pulls in front
of a segment's first group: :meth:`Shorten.__call__` zeroes those (as for the sequence's
start). Inner tokens inherit the segment of their group's last outer token (``seg[::k]``),
attention at every depth is masked to the segment and each token cross-attends only to its own
mesh's condition tokens; RoPE sees row positions, which within a segment differ from the
unpacked ones by a constant, so every segment's logits equal the unpacked forward's.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any, Protocol

import flax.linen as nn
import jax
import jax.numpy as jnp

from sato_jax.model.attention import AttentionKernel
from sato_jax.model.blocks import DecoderBlock, ScannedDecoderBlock, remat_block, scan_block
from sato_jax.model.config import ModelConfig
from sato_jax.model.norms import RMSNorm
from sato_jax.model.partitioning import constrain
from sato_jax.model.projection import fan_in_init, logical_param, project
from sato_jax.tokenizer import vocab

SlidingWindow = int | Sequence[int | None] | None


def dtype_of(name: str):
    return {"float32": jnp.float32, "bfloat16": jnp.bfloat16}[name]


class _Resampling(nn.Module):
    """Base of :class:`Shorten` and :class:`Upsample`: factor k, width D and one ``kernel``."""

    factor: int
    width: int
    dtype: jnp.dtype = jnp.float32
    param_dtype: jnp.dtype = jnp.float32

    def _kernel(self, in_axis, out_axis, shape: tuple[int, ...], axes: tuple[str, ...]) -> jax.Array:
        init = fan_in_init(in_axis, out_axis)
        return logical_param(self, "kernel", init, shape, axes, self.param_dtype)


class Shorten(_Resampling):
    """Shift right by k−1, then pool k tokens: kernel [k, D, D] ("shorten", "embed", "pool_out")."""

    def setup(self):
        shape = (self.factor, self.width, self.width)
        self.kernel = self._kernel((0, 1), 2, shape, ("shorten", "embed", "pool_out"))

    def pool(self, groups: jax.Array) -> jax.Array:
        """groups [B, J, k, D] (already shifted: group j = outer jk−k+1..jk) → [B, J, D]."""
        return project("bjrd,rde->bje", groups.astype(self.dtype), self.kernel.astype(self.dtype))

    def __call__(self, x: jax.Array, segment_ids: jax.Array | None = None) -> jax.Array:
        """x [B, L, D] (L % k == 0) → [B, L/k, D]; ``segment_ids`` [B, L] (packed rows): a group
        keeps only the entries of its last token's segment (the others are zero, like the pad)."""
        batch, length, width = x.shape
        k = self.factor
        shifted = jnp.pad(x, ((0, 0), (k - 1, 0), (0, 0)))[:, :length]
        groups = shifted.reshape(batch, length // k, k, width)
        if segment_ids is not None:
            seg = jnp.pad(segment_ids, ((0, 0), (k - 1, 0)), constant_values=-1)[:, :length]
            seg = seg.reshape(batch, length // k, k)
            groups = jnp.where((seg == seg[..., -1:])[..., None], groups, jnp.zeros((), groups.dtype))
        return self.pool(groups)


class Upsample(_Resampling):
    """Linear projection of each inner token to k outer tokens: kernel [D, k, D]."""

    def setup(self):
        shape = (self.width, self.factor, self.width)
        self.kernel = self._kernel(0, (1, 2), shape, ("embed", "shorten", "pool_out"))

    def expand(self, y: jax.Array) -> jax.Array:
        """y [B, J, D] → [B, J, k, D]: vector r of inner token j goes to outer position jk + r."""
        return project("bjd,dre->bjre", y.astype(self.dtype), self.kernel.astype(self.dtype))

    def __call__(self, y: jax.Array) -> jax.Array:
        """y [B, J, D] → [B, J·k, D]."""
        batch, inner, width = y.shape
        return self.expand(y).reshape(batch, inner * self.factor, width)


def attention_kernel(cfg: ModelConfig) -> AttentionKernel:
    """The attention kernel of ``cfg`` (``attention_impl`` + the blockwise block sizes)."""
    return AttentionKernel(cfg.attention_impl, cfg.attention_block_q, cfg.attention_block_kv)


def window_per_depth(sliding_window: SlidingWindow, num_depths: int) -> tuple[int | None, ...]:
    """None | int (same count of that depth's tokens at every depth) | one entry per depth."""
    if sliding_window is None or isinstance(sliding_window, int):
        if isinstance(sliding_window, int) and sliding_window < 1:
            raise ValueError(f"sliding_window must be >= 1, got {sliding_window}")
        return (sliding_window,) * num_depths
    windows = tuple(sliding_window)
    if len(windows) != num_depths:
        raise ValueError(f"sliding_window needs one entry per depth ({num_depths}), got {windows}")
    return windows


def depth_positions(x: jax.Array) -> jax.Array:
    """Positions 0..T−1 of a depth's tokens x [B, T, ...] → [B, T] int32 (RoPE)."""
    return jnp.broadcast_to(jnp.arange(x.shape[1], dtype=jnp.int32), x.shape[:2])


class DepthPass(Protocol):
    """What one pass through the hourglass does at each stage of :func:`walk_depths`.

    Implemented by the training forward (:class:`FullPass`) and by the cached sampler's prefill
    and one-token step (``sato_jax.sampling.decoder``); each keeps whatever state it needs.
    """

    def positions(self, depth: int, x: jax.Array) -> jax.Array:
        """[B, T] int32 positions, in depth-``depth`` tokens, of x [B, T, D] (RoPE, cache slots)."""
        ...

    def blocks(self, level: int, depth: int, x: jax.Array, positions: jax.Array) -> jax.Array:
        """x [B, T, D] after the blocks of ``level`` (at ``depth``: its window, its caches)."""
        ...

    def shorten(self, depth: int, x: jax.Array) -> jax.Array | None:
        """Inner tokens [B, J, D] pooled from level ``depth``'s output x, or None if none completes."""
        ...

    def upsample(self, depth: int, x: jax.Array, inner: jax.Array | None) -> jax.Array:
        """x plus the upsampled inner-depth output ``inner`` [B, J, D] (None: no inner token ran)."""
        ...


def walk_depths(depth_pass: DepthPass, num_inner: int, depth: int, x: jax.Array) -> jax.Array:
    """The hourglass at ``depth`` (steps 1-5 of the module docstring): x [B, T, D] → [B, T, D].

    ``num_inner`` = s, the number of shortenings. The depth_pass decides how each step runs;
    the walk fixes the order and which levels run at which depth.
    """
    positions = depth_pass.positions(depth, x)
    x = depth_pass.blocks(depth, depth, x, positions)
    if depth == num_inner:
        return x
    inner = depth_pass.shorten(depth, x)
    if inner is not None:
        inner = walk_depths(depth_pass, num_inner, depth + 1, inner)
    x = depth_pass.upsample(depth, x, inner)
    return depth_pass.blocks(2 * num_inner - depth, depth, x, positions)


@dataclasses.dataclass(frozen=True)
class FullPass:
    """The training forward: every block over the whole depth, shorten / upsample the full length."""

    decoder: Any  # a bound HourglassDecoder
    cond: Any  # condition tokens [B, M, Dc] (or per-block (k, v) pairs)
    windows: tuple[int | None, ...]
    # Packed rows: token segment ids [B, L_d] per depth, and the condition tokens' [1, M].
    segment_ids: tuple[jax.Array, ...] | None = None
    cond_segments: jax.Array | None = None

    def positions(self, depth: int, x: jax.Array) -> jax.Array:
        return depth_positions(x)

    def blocks(self, level: int, depth: int, x: jax.Array, positions: jax.Array) -> jax.Array:
        segments = None if self.segment_ids is None else (self.segment_ids[depth], self.cond_segments)
        with jax.named_scope(f"level{level}"):  # named scopes: what a profile shows, nothing else
            if self.decoder.cfg.scan_layers:  # at most one scanned module: all the level's blocks
                for scanned in self.decoder.blocks[level]:
                    x, _ = scanned(x, positions, self.cond, self.windows[depth], segments)
                return x
            for block in self.decoder.blocks[level]:
                x = block(x, positions, self.cond, self.windows[depth], None, segments)
        return x

    def shorten(self, depth: int, x: jax.Array) -> jax.Array:
        segments = None if self.segment_ids is None else self.segment_ids[depth]
        with jax.named_scope(f"shorten{depth}"):
            return self.decoder.shorten[depth](x, segments)

    def upsample(self, depth: int, x: jax.Array, inner: jax.Array) -> jax.Array:
        with jax.named_scope(f"upsample{depth}"):
            return x + self.decoder.upsample[depth](inner).astype(x.dtype)


class HourglassDecoder(nn.Module):
    """Token embedding → hourglass of DecoderBlocks → RMSNorm → logits [B, L, V] float32."""

    cfg: ModelConfig
    cond_width: int

    def setup(self):
        cfg = self.cfg
        kw = dict(dtype=dtype_of(cfg.compute_dtype), param_dtype=dtype_of(cfg.param_dtype))
        block_cls = remat_block(DecoderBlock, cfg.remat, static_argnums=(4,))
        block_args = (cfg.width, self.cond_width, cfg.heads, cfg.mlp, cfg.mlp_ratio, cfg.rope_theta)
        block_kw = dict(attention_impl=attention_kernel(cfg), **kw)
        self.embed = logical_param(
            self,
            "embed",
            nn.initializers.normal(1.0),
            (cfg.vocab_size, cfg.width),
            ("vocab", "embed"),
            kw["param_dtype"],
        )
        if cfg.scan_layers:  # one nn.scan per level (sliding_window stays static: argnum 4)
            scanned = remat_block(ScannedDecoderBlock, cfg.remat, static_argnums=(4,))
            self.blocks = [
                [scan_block(scanned, n, 4)(*block_args, name=f"level{i}_blocks", **block_kw)] if n else []
                for i, n in enumerate(cfg.levels)
            ]
        else:
            self.blocks = [
                [block_cls(*block_args, name=f"level{i}_block{j}", **block_kw) for j in range(n)]
                for i, n in enumerate(cfg.levels)
            ]
        self.shorten = [Shorten(k, cfg.width, name=f"shorten{d}", **kw) for d, k in enumerate(cfg.shortening)]
        self.upsample = [
            Upsample(k, cfg.width, name=f"upsample{d}", **kw) for d, k in enumerate(cfg.shortening)
        ]
        self.final_norm = RMSNorm(**kw)
        self.head = logical_param(
            self,
            "head",
            fan_in_init(0, 1),
            (cfg.width, cfg.vocab_size),
            ("embed", "vocab"),
            kw["param_dtype"],
        )

    # --- pieces the cached sampler reuses -------------------------------------------------
    def embed_tokens(self, tokens: jax.Array) -> jax.Array:
        """tokens [B, L] int32 → [B, L, D] in the compute dtype.

        The table is gathered whole (its ``embed`` axis unsplit, as FSDP gathers every weight for
        use) before the lookup: from a table split on ``embed`` the lookup's [B, L, D] gradient
        would have to go from batch- to embed-sharded for the scatter-add, which the SPMD
        partitioner does by replicating it ("involuntary full rematerialization" of an f32
        [B, 9216, 1024] at paper scale)."""
        table = constrain(self.embed, ("vocab", None))
        x = jnp.take(table, tokens, axis=0).astype(dtype_of(self.cfg.compute_dtype))
        return constrain(x, ("batch", "length", "embed"))

    def logits(self, x: jax.Array) -> jax.Array:
        """x [B, L, D] → logits [B, L, V] float32; padded ids (≥ VOCAB_SIZE) are −inf."""
        with jax.named_scope("head"):
            h = self.final_norm(x)
            dtype = dtype_of(self.cfg.compute_dtype)
            out = project("btd,dv->btv", h, self.head.astype(dtype), jnp.float32)
            out = constrain(out, ("batch", "length", "vocab"))
            real = jnp.arange(self.cfg.vocab_size) < vocab.VOCAB_SIZE
            return jnp.where(real, out, -jnp.inf)

    # --- full (training) pass ---------------------------------------------------------------
    def __call__(
        self,
        tokens: jax.Array,
        cond: jax.Array,
        sliding_window: SlidingWindow = None,
        segment_ids: jax.Array | None = None,
        cond_segments: jax.Array | None = None,
    ) -> jax.Array:
        """tokens [B, L] int32, cond [B, M, Dc] → logits [B, L, V] float32 (t predicts t+1).

        Packed rows: ``segment_ids`` [B, L] int32 (0 = padding; each segment starting at a
        multiple of k_1···k_s) and ``cond_segments`` [1, M] int32, the segment of each condition
        token (module docstring).
        """
        length = tokens.shape[1]
        multiple = math.prod(self.cfg.shortening)
        padded = -(-length // multiple) * multiple
        if padded != length:
            tokens = jnp.pad(tokens, ((0, 0), (0, padded - length)), constant_values=vocab.PAD)
        per_depth = None
        if segment_ids is not None:
            per_depth = [jnp.pad(segment_ids.astype(jnp.int32), ((0, 0), (0, padded - length)))]
            for k in self.cfg.shortening:
                per_depth.append(per_depth[-1][:, ::k])  # inner token j ends its group at outer jk
            per_depth = tuple(per_depth)
        windows = window_per_depth(sliding_window, len(self.cfg.shortening) + 1)
        full_pass = FullPass(self, cond, windows, per_depth, cond_segments)
        x = walk_depths(full_pass, len(self.cfg.shortening), 0, self.embed_tokens(tokens))
        return self.logits(x[:, :length])
