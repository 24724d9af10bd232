"""512³ quantization and the three-level hierarchical codes (SPEC §2.1); the normalization before
quantizing is `sato_jax.mesh.normalize_vertices`.

A quantized vertex is ``q = (qx, qy, qz)``, each in ``[0, 512)``. Two packed forms are used:

* the *cell key* ``qz << 18 | qy << 9 | qx`` (int64): sorting it sorts vertices by (z, y, x),
  the vertex order of SPEC §2.3;
* the *level codes* ``(c1, c2, c3)`` with per-axis ``q = a*128 + b*16 + c`` and z-major packing
  ``c1 = (az*4 + ay)*4 + ax``, ``c2 = (bz*8 + by)*8 + bx``, ``c3 = (cz*16 + cy)*16 + cx``.
"""

from __future__ import annotations

import numpy as np

from sato_jax.mesh.normalize import normalize_vertices
from sato_jax.tokenizer.vocab import GRID

_AXIS_BITS = 9  # log2(GRID)


def quantize(vertices) -> np.ndarray:
    """(N, 3) float → (N, 3) int64 grid cells, exactly SPEC §2.1 in float64:
    ``clip(floor(((x - (lo + hi)/2) / max(hi - lo) + 0.5) * 512), 0, 511)``."""
    unit = normalize_vertices(vertices)
    return np.clip(np.floor((unit + 0.5) * GRID), 0, GRID - 1).astype(np.int64)


def dequantize(q) -> np.ndarray:
    """(N, 3) int grid cells → (N, 3) float32 cell centres ``(q + 0.5) / 512 - 0.5``."""
    q = np.asarray(q, dtype=np.float64)
    return ((q + 0.5) / GRID - 0.5).astype(np.float32)


def cell_keys(q) -> np.ndarray:
    """(N, 3) int64 cells → (N,) int64 packed keys ``qz << 18 | qy << 9 | qx`` (sort = (z, y, x))."""
    q = np.asarray(q, dtype=np.int64)
    return (q[:, 2] << (2 * _AXIS_BITS)) | (q[:, 1] << _AXIS_BITS) | q[:, 0]


def keys_to_cells(keys) -> np.ndarray:
    """(N,) int64 packed keys → (N, 3) int64 cells (inverse of `cell_keys`)."""
    keys = np.asarray(keys, dtype=np.int64)
    mask = GRID - 1
    return np.stack([keys & mask, (keys >> _AXIS_BITS) & mask, keys >> (2 * _AXIS_BITS)], axis=1)


def level_codes(q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 3) int64 cells → (c1 (N,) in [0,64), c2 (N,) in [0,512), c3 (N,) in [0,4096)), int64."""
    q = np.asarray(q, dtype=np.int64)
    a, b, c = q >> 7, (q >> 4) & 7, q & 15
    c1 = (a[:, 2] * 4 + a[:, 1]) * 4 + a[:, 0]
    c2 = (b[:, 2] * 8 + b[:, 1]) * 8 + b[:, 0]
    c3 = (c[:, 2] * 16 + c[:, 1]) * 16 + c[:, 0]
    return c1, c2, c3


def codes_to_cells(c1, c2, c3) -> np.ndarray:
    """Level codes (each (N,) int) → (N, 3) int64 cells (inverse of `level_codes`)."""
    c1, c2, c3 = (np.asarray(c, dtype=np.int64) for c in (c1, c2, c3))
    a = np.stack([c1 & 3, (c1 >> 2) & 3, c1 >> 4], axis=1)
    b = np.stack([c2 & 7, (c2 >> 3) & 7, c2 >> 6], axis=1)
    c = np.stack([c3 & 15, (c3 >> 4) & 15, c3 >> 8], axis=1)
    return a * 128 + b * 16 + c
