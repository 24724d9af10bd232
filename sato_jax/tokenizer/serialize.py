"""Strips → tokens with strip/island markers and prefix sharing (SPEC §2.4), vectorized."""

from __future__ import annotations

import numpy as np

from sato_jax.tokenizer import vocab
from sato_jax.tokenizer.quantize import keys_to_cells, level_codes
from sato_jax.tokenizer.strips import Strips


def serialize(strips: Strips, keys: np.ndarray) -> np.ndarray:
    """Token sequence ``BOS, vertex tokens..., EOS`` as (T,) int32.

    strips: the concatenated strips; keys: (V,) int64 cell keys of the vertex ids in `strips`.
    A strip's first vertex is ``(C1t|C1uv, C2, C3)``; any other vertex shares its prefix with the
    previous vertex: same c1 and c2 → ``C3``; same c1 → ``C2, C3``; else ``C1geo, C2, C3``.
    """
    n = len(strips.vertices)
    if n == 0:
        return np.array([vocab.BOS, vocab.EOS], np.int32)
    c1, c2, c3 = level_codes(keys_to_cells(keys[strips.vertices]))
    first = np.zeros(n, bool)
    first[strips.strip_start] = True
    c1_offset = np.full(n, vocab.C1GEO_OFFSET, np.int64)
    c1_offset[strips.strip_start] = np.where(strips.island_start, vocab.C1UV_OFFSET, vocab.C1T_OFFSET)
    same_c1 = np.zeros(n, bool)
    same_c1[1:] = c1[1:] == c1[:-1]
    same_c2 = np.zeros(n, bool)
    same_c2[1:] = c2[1:] == c2[:-1]
    emit_c1 = first | ~same_c1
    emit_c2 = emit_c1 | ~same_c2
    table = np.stack([c1 + c1_offset, c2 + vocab.C2_OFFSET, c3 + vocab.C3_OFFSET], axis=1)
    emit = np.stack([emit_c1, emit_c2, np.ones(n, bool)], axis=1)
    body = table[emit]  # row-major: per vertex (c1?, c2?, c3)
    out = np.empty(len(body) + 2, np.int32)
    out[0], out[-1] = vocab.BOS, vocab.EOS
    out[1:-1] = body
    return out
