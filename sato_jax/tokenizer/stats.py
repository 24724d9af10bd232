"""Sequence/mesh statistics (SPEC §2.4) and the exact round-trip check (SPEC §2.5)."""

from __future__ import annotations

import numpy as np

from sato_jax.tokenizer import vocab
from sato_jax.tokenizer.cleanup import Mode, prepare_mesh
from sato_jax.tokenizer.decode import decode
from sato_jax.tokenizer.encode import encode
from sato_jax.tokenizer.quantize import cell_keys


def sequence_stats(tokens) -> dict:
    """Counts over a token sequence (ids outside the level range are not level tokens).

    Returns tokens (length, BOS/EOS included), level_tokens, c1/c2/c3 token counts, frac_c1/c2/c3
    (shares of the level tokens; C1 = C1geo + C1t + C1uv), strips (C1t + C1uv tokens) and islands
    (C1uv tokens; 1 for a non-empty sequence without any: the implicit island).
    """
    t = np.asarray(tokens, dtype=np.int64).reshape(-1)
    n_c1 = int(((t >= 0) & (t < vocab.C2_OFFSET)).sum())
    n_c2 = int(((t >= vocab.C2_OFFSET) & (t < vocab.C3_OFFSET)).sum())
    n_c3 = int(((t >= vocab.C3_OFFSET) & (t < vocab.NUM_LEVEL_TOKENS)).sum())
    n_level = n_c1 + n_c2 + n_c3
    n_uv = int(((t >= vocab.C1UV_OFFSET) & (t < vocab.C2_OFFSET)).sum())
    n_t = int(((t >= vocab.C1T_OFFSET) & (t < vocab.C1UV_OFFSET)).sum())
    denom = max(n_level, 1)
    return {
        "tokens": int(len(t)),
        "level_tokens": n_level,
        "c1_tokens": n_c1,
        "c2_tokens": n_c2,
        "c3_tokens": n_c3,
        "frac_c1": n_c1 / denom,
        "frac_c2": n_c2 / denom,
        "frac_c3": n_c3 / denom,
        "strips": n_t + n_uv,
        "islands": n_uv if n_uv else int(n_level > 0),
    }


def mesh_stats(tokens, num_faces: int) -> dict:
    """`sequence_stats` plus faces and compression rate = tokens / (faces × 9) (NaN for no face).

    num_faces: faces the sequence encodes (after clean-up, in its mode: a quad counts once)."""
    stats = sequence_stats(tokens)
    stats["faces"] = int(num_faces)
    stats["comp_rate"] = stats["tokens"] / (9 * num_faces) if num_faces else float("nan")
    return stats


TOKENS_PER_VERTEX_MAX = 3  # (C1, C2, C3): a vertex sharing no prefix with the one before


def max_tokens_per_face(mode: Mode, count_faces_as: str = "triangles") -> int:
    """Worst-case tokens per face of any mesh's sequence (BOS and EOS aside), per counted face.

    A strip of n vertices costs at most 3n tokens (every strip's first vertex is a full
    ``C1t|C1uv, C2, C3``; a later one at most ``C1geo, C2, C3``; an island marker replaces C1t) and
    gives n − 2 triangles (tri mode), or in quad mode a seed quad (4 vertices) or triangle (3) plus
    one face per further 2 (quad) or 1 (final triangle) vertices. The worst case is every face its
    own strip with no shared prefix: 9 tokens per triangle, 12 per quad. Per face counted as
    ``data.filters.count_faces_as``: "triangles" (a quad counts 2) → 9 in both modes; "polygons"
    → 12 in quad mode, 18 in tri mode (a stored quad is split into two triangles). The paper's
    compression rate, tokens / (faces × 9), is therefore at most this / 9 (1.0 per triangle).
    """
    if mode not in ("tri", "quad"):
        raise ValueError(f"mode must be 'tri' or 'quad', got {mode!r}")
    if count_faces_as == "triangles":
        return 3 * TOKENS_PER_VERTEX_MAX
    if count_faces_as == "polygons":
        return 4 * TOKENS_PER_VERTEX_MAX if mode == "quad" else 6 * TOKENS_PER_VERTEX_MAX
    raise ValueError(f"count_faces_as must be 'triangles' or 'polygons', got {count_faces_as!r}")


def canonical_faces(faces, keys) -> np.ndarray:
    """(F, 4) faces (-1 padded) over vertices with (N,) cell keys → (F, 5) int64 rows, equal exactly
    when two faces are the same cyclic sequence of cells in either orientation: the 4 sorted keys
    (-1 first for triangles) and, for quads, the key opposite the lowest corner (-1 for triangles)."""
    faces = np.asarray(faces, dtype=np.int64)
    k = np.where(faces >= 0, np.asarray(keys, np.int64)[np.maximum(faces, 0)], -1)
    quad = faces[:, 3] >= 0
    low = np.argmin(np.where(k < 0, np.iinfo(np.int64).max, k), axis=1)
    opposite = np.where(quad, k[np.arange(len(k)), (low + 2) % 4], -1)
    return np.concatenate([np.sort(k, axis=1), opposite[:, None]], axis=1)


def roundtrip_exact(vertices, faces, *, mode: Mode = "tri", face_island=None) -> bool:
    """True when ``decode(encode(mesh, mode), mode)`` gives exactly the cleaned quantized face set
    (faces as cyclic cell sequences, either orientation) and, with `face_island`, the same island
    partition of those faces. Raises ValueError on inputs `encode` rejects."""
    clean = prepare_mesh(vertices, faces, mode=mode, face_island=face_island)
    decoded = decode(encode(vertices, faces, mode=mode, face_island=face_island), mode=mode)
    want = canonical_faces(clean.faces, clean.keys)
    got = canonical_faces(decoded.faces, cell_keys(decoded.cells))
    if len(want) != len(got):
        return False
    want_order, got_order = np.lexsort(want.T[::-1]), np.lexsort(got.T[::-1])
    if not np.array_equal(want[want_order], got[got_order]):
        return False
    if face_island is None:
        return True
    pairs = np.stack([clean.face_island[want_order], decoded.face_island[got_order].astype(np.int64)], axis=1)
    unique_pairs = np.unique(pairs, axis=0)
    n_a, n_b = len(np.unique(pairs[:, 0])), len(np.unique(pairs[:, 1]))
    return len(unique_pairs) == n_a == n_b
