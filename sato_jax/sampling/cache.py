"""Static (preallocated) decode cache of the hourglass decoder: layout, allocation, size.

Depth ``d`` (0 = outer) advances once every ``P_d = k_1···k_d`` outer tokens. Every
self-attention layer of a level at depth ``d`` owns a ring buffer of ``C_d`` slots in that
depth's token units; a token at depth position ``p`` lives in slot ``p % C_d``:

* with a sliding window ``W_d``: ``C_d = min(W_d, N_d)`` — the cache never grows with the output;
* without one: ``C_d = N_d``, ``N_d = ceil(max_positions / P_d)`` the depth's tokens ever needed.

Default windows (:func:`trained_windows`): what each depth saw in training. A training window of
``W`` outer tokens (``model.window``, full causal) holds ``ceil(W / P_d)`` tokens at depth ``d`` that
carry real data: inner token ``j`` pools outer positions up to ``j·P_d`` and feeds back into outer
positions ``j·P_d …``, so ``j ≤ (W − 1) / P_d``. (The hourglass pads the W tokens with PAD to a
multiple of ``prod(k)``, so depth d runs at ``ceil(W / prod(k))·prod(k) / P_d`` tokens; the extra
inner tokens see only padding and feed only padded, loss-masked outer positions, so no trained
query ever looked further back than ``ceil(W / P_d) − 1`` tokens of its depth.) The window of
depth ``d`` is therefore ``W_d = ceil(W / P_d)``: RoPE distances never exceed the trained ones.

The cache pytree (a dict; every array has the batch first):

* ``position`` [] int32 — outer tokens processed so far (the next token's position);
* ``kv`` — per level ``i``, per block ``j``: ``{"k", "v": [B, C_d, H, Dh], "positions": [B, C_d]
  int32 (−1 = empty)}`` with ``d = min(i, 2s − i)``;
* ``pool`` — per depth ``d < s``: [B, k_{d+1} − 1, D], the last k−1 activations after level d's
  blocks (the shortening's shifted group), zeros before the start;
* ``up`` — per depth ``d < s``: [B, k_{d+1}, D], the upsampled vectors of the newest inner token;
* ``cond`` — per level, per block: the cross-attention (k, v) [B, M, H, Dh] of the condition.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sato_jax.model import layer_stacking
from sato_jax.model.config import ModelConfig
from sato_jax.model.hourglass import dtype_of, window_per_depth
from sato_jax.model.kv_cache import init_kv_cache


class CacheSpec(NamedTuple):
    """Static layout of a decode cache (hashable: a jit static argument).

    shortening: k per depth transition; windows: sliding window per depth (None = full causal);
    lengths: ring slots C_d per depth; batch: rows; max_positions: outer positions it is exact for
    without a window.
    """

    shortening: tuple[int, ...]
    windows: tuple[int | None, ...]
    lengths: tuple[int, ...]
    batch: int
    max_positions: int

    @property
    def num_depths(self) -> int:
        return len(self.shortening) + 1

    @property
    def superstep(self) -> int:
        """Outer tokens after which every depth's schedule repeats: prod(k)."""
        return math.prod(self.shortening)

    def stride(self, depth: int) -> int:
        """Outer tokens per token of ``depth``: P_d = k_1···k_d."""
        return math.prod(self.shortening[:depth])

    def level_depth(self, level: int) -> int:
        s = len(self.shortening)
        return min(level, 2 * s - level)


def trained_windows(shortening: Sequence[int], window: int) -> tuple[int, ...]:
    """Per-depth windows ``ceil(window / P_d)`` of a model trained on ``window``-token windows.

    Depth ``d``'s window in its own tokens (``P_d = k_1···k_d``); see the module docstring for
    why this is exactly the context each depth saw in training.
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    return tuple(-(-int(window) // math.prod(shortening[:d])) for d in range(len(shortening) + 1))


def make_cache_spec(
    cfg: ModelConfig,
    batch: int,
    max_positions: int,
    sliding_window: int | Sequence[int | None] | None | str = "model",
) -> CacheSpec:
    """Layout for ``batch`` rows and up to ``max_positions`` outer tokens (prompt + generated).

    ``sliding_window``: ``"model"`` (default) = the per-depth training windows
    ``trained_windows(cfg.shortening, cfg.window)``, i.e. ``ceil(cfg.window / P_d)`` tokens at depth
    ``d``; an int (that many tokens at *every* depth, each depth counting its own tokens, as
    :func:`sato_jax.model.hourglass.window_per_depth` does for an int), one entry per depth, or None
    (no window: the cache holds every position). The full forward with ``sliding_window=spec.windows``
    computes what this cache does.
    """
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    if max_positions < 1:
        raise ValueError(f"max_positions must be >= 1, got {max_positions}")
    shortening = tuple(int(k) for k in cfg.shortening)
    num_depths = len(shortening) + 1
    if isinstance(sliding_window, str):
        if sliding_window != "model":
            raise ValueError(
                f"sliding_window must be 'model', an int, a sequence or None, got {sliding_window!r}"
            )
        sliding_window = trained_windows(shortening, cfg.window)
    window = sliding_window
    windows = window_per_depth(window, num_depths)
    lengths = []
    for d, w in enumerate(windows):
        needed = -(-max_positions // math.prod(shortening[:d]))
        lengths.append(needed if w is None else min(int(w), needed))
    return CacheSpec(shortening, windows, tuple(lengths), int(batch), int(max_positions))


def empty_cache(cfg: ModelConfig, spec: CacheSpec, cond_kv) -> dict:
    """All-empty cache arrays for ``spec`` (``cond_kv``: per level, per block, a (k, v) pair)."""
    dtype = dtype_of(cfg.compute_dtype)
    heads, head_dim = cfg.heads, cfg.width // cfg.heads
    kv = tuple(
        tuple(
            init_kv_cache(spec.batch, spec.lengths[spec.level_depth(i)], heads, head_dim, dtype)
            for _ in range(n)
        )
        for i, n in enumerate(cfg.levels)
    )
    pool = tuple(jnp.zeros((spec.batch, k - 1, cfg.width), dtype) for k in spec.shortening)
    up = tuple(jnp.zeros((spec.batch, k, cfg.width), dtype) for k in spec.shortening)
    return {"position": jnp.zeros((), jnp.int32), "kv": kv, "pool": pool, "up": up, "cond": cond_kv}


def cache_nbytes(cache: dict, include_cond: bool = True) -> int:
    """Bytes held by a cache pytree (or one of ShapeDtypeStructs)."""
    parts = cache if include_cond else {k: v for k, v in cache.items() if k != "cond"}
    return int(sum(np.prod(x.shape) * jnp.dtype(x.dtype).itemsize for x in jax.tree.leaves(parts)))


def bytes_read_per_token(cfg: ModelConfig, spec: CacheSpec, cache: dict, params: dict) -> float:
    """Average bytes a decode step must read, per outer token.

    Level ``i`` runs every ``P_{d(i)}`` tokens and reads its blocks' parameters, KV caches and
    cross-attention K/V; every token reads the embedding row, the final norm and the logit head.
    """
    dec = layer_stacking.unrolled(params, cfg)["decoder"]

    def nbytes(tree) -> int:
        return int(sum(np.prod(x.shape) * jnp.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree)))

    total = (
        nbytes(dec["head"]) + nbytes(dec["final_norm"]) + dec["embed"].shape[1] * dec["embed"].dtype.itemsize
    )
    for i, n in enumerate(cfg.levels):
        stride = spec.stride(spec.level_depth(i))
        level = sum(
            nbytes(dec[f"level{i}_block{j}"]) - nbytes(dec[f"level{i}_block{j}"]["cross_attn"]["kv"])
            for j in range(n)
        )
        level += nbytes(cache["kv"][i]) + nbytes(cache["cond"][i])
        total += level / stride
    for d in range(len(spec.shortening)):
        total += (nbytes(dec[f"shorten{d}"]) + nbytes(dec[f"upsample{d}"])) / spec.stride(d + 1)
    return float(total)
