"""Hourglass decoder (Nawrot et al. 2021; Meshtron): causal blocks at shrinking lengths.

``levels = [n_0, ..., n_2s]`` blocks per level, ``shortening = [k_1, ..., k_s]``. Level i
(0 ≤ i ≤ 2s) runs at *depth* ``d = min(i, 2s − i)``, i.e. at length ``L / (k_1···k_d)``.
Parameter names: ``level{i}_block{j}`` (DecoderBlock), ``shorten{d}`` / ``upsample{d}``
between depth d and d+1, ``embed``, ``final_norm``, ``head``.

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

Any input length L ≥ 1 is padded at the end (with PAD) to a multiple of k_1···k_s and
the logits are cropped back to L; end padding cannot affect earlier positions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from sato_jax.model.blocks import DecoderBlock
from sato_jax.model.config import ModelConfig
from sato_jax.model.norms import RMSNorm
from sato_jax.model.partitioning import constrain
from sato_jax.model.projection import fan_in_init, logical_param, project
from sato_jax.tokenizer import vocab

SlidingWindow = int | Sequence[int | None] | None


def dtype_of(name: str):
    return {"float32": jnp.float32, "bfloat16": jnp.bfloat16}[name]


class Shorten(nn.Module):
    """Shift right by k−1, then pool k tokens: kernel [k, D, D] ("shorten", "embed", "pool_out")."""

    factor: int
    width: int
    dtype: jnp.dtype = jnp.float32
    param_dtype: jnp.dtype = jnp.float32

    def setup(self):
        self.kernel = logical_param(
            self,
            "kernel",
            fan_in_init((0, 1), 2),
            (self.factor, self.width, self.width),
            ("shorten", "embed", "pool_out"),
            self.param_dtype,
        )

    def pool(self, groups: jax.Array) -> jax.Array:
        """groups [B, J, k, D] (already shifted: group j = outer jk−k+1..jk) → [B, J, D]."""
        return project("bjrd,rde->bje", groups.astype(self.dtype), self.kernel.astype(self.dtype))

    def __call__(self, x: jax.Array) -> jax.Array:
        """x [B, L, D] (L % k == 0) → [B, L/k, D]."""
        batch, length, width = x.shape
        k = self.factor
        shifted = jnp.pad(x, ((0, 0), (k - 1, 0), (0, 0)))[:, :length]
        return self.pool(shifted.reshape(batch, length // k, k, width))


class Upsample(nn.Module):
    """Linear projection of each inner token to k outer tokens: kernel [D, k, D]."""

    factor: int
    width: int
    dtype: jnp.dtype = jnp.float32
    param_dtype: jnp.dtype = jnp.float32

    def setup(self):
        self.kernel = logical_param(
            self,
            "kernel",
            fan_in_init(0, (1, 2)),
            (self.width, self.factor, self.width),
            ("embed", "shorten", "pool_out"),
            self.param_dtype,
        )

    def expand(self, y: jax.Array) -> jax.Array:
        """y [B, J, D] → [B, J, k, D]: vector r of inner token j goes to outer position jk + r."""
        return project("bjd,dre->bjre", y.astype(self.dtype), self.kernel.astype(self.dtype))

    def __call__(self, y: jax.Array) -> jax.Array:
        """y [B, J, D] → [B, J·k, D]."""
        batch, inner, width = y.shape
        return self.expand(y).reshape(batch, inner * self.factor, width)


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


class HourglassDecoder(nn.Module):
    """Token embedding → hourglass of DecoderBlocks → RMSNorm → logits [B, L, V] float32."""

    cfg: ModelConfig
    cond_width: int

    def setup(self):
        cfg = self.cfg
        kw = dict(dtype=dtype_of(cfg.compute_dtype), param_dtype=dtype_of(cfg.param_dtype))
        block_cls = nn.remat(DecoderBlock, static_argnums=(4,)) if cfg.remat else DecoderBlock
        self.embed = logical_param(
            self,
            "embed",
            nn.initializers.normal(1.0),
            (cfg.vocab_size, cfg.width),
            ("vocab", "embed"),
            kw["param_dtype"],
        )
        self.blocks = [
            [
                block_cls(
                    cfg.width,
                    self.cond_width,
                    cfg.heads,
                    cfg.mlp,
                    cfg.mlp_ratio,
                    cfg.rope_theta,
                    name=f"level{i}_block{j}",
                    attention_impl=cfg.attention_impl,
                    **kw,
                )
                for j in range(n)
            ]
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
        """tokens [B, L] int32 → [B, L, D] in the compute dtype."""
        x = jnp.take(self.embed, tokens, axis=0).astype(dtype_of(self.cfg.compute_dtype))
        return constrain(x, ("batch", "length", "embed"))

    def logits(self, x: jax.Array) -> jax.Array:
        """x [B, L, D] → logits [B, L, V] float32; padded ids (≥ VOCAB_SIZE) are −inf."""
        h = self.final_norm(x)
        dtype = dtype_of(self.cfg.compute_dtype)
        out = project("btd,dv->btv", h, self.head.astype(dtype), jnp.float32)
        out = constrain(out, ("batch", "length", "vocab"))
        real = jnp.arange(self.cfg.vocab_size) < vocab.VOCAB_SIZE
        return jnp.where(real, out, -jnp.inf)

    # --- full (training) pass ---------------------------------------------------------------
    def _run_depth(self, depth: int, x: jax.Array, cond, windows) -> jax.Array:
        num_inner = len(self.cfg.shortening)
        positions = jnp.broadcast_to(jnp.arange(x.shape[1], dtype=jnp.int32), x.shape[:2])
        for block in self.blocks[depth]:
            x = block(x, positions, cond, windows[depth])
        if depth == num_inner:
            return x
        inner = self._run_depth(depth + 1, self.shorten[depth](x), cond, windows)
        x = x + self.upsample[depth](inner).astype(x.dtype)
        for block in self.blocks[2 * num_inner - depth]:
            x = block(x, positions, cond, windows[depth])
        return x

    def __call__(self, tokens: jax.Array, cond: jax.Array, sliding_window: SlidingWindow = None) -> jax.Array:
        """tokens [B, L] int32, cond [B, M, Dc] → logits [B, L, V] float32 (t predicts t+1)."""
        length = tokens.shape[1]
        multiple = math.prod(self.cfg.shortening)
        padded = -(-length // multiple) * multiple
        if padded != length:
            tokens = jnp.pad(tokens, ((0, 0), (0, padded - length)), constant_values=vocab.PAD)
        windows = window_per_depth(sliding_window, len(self.cfg.shortening) + 1)
        x = self._run_depth(0, self.embed_tokens(tokens), cond, windows)
        return self.logits(x[:, :length])
