"""Token sequence → mesh (SPEC §2.5). Vectorized; accepts any integer sequence and never raises for
its tokens (an unknown ``mode`` / ``weld`` is a ValueError).

Token semantics (what the vectorized code computes, equivalent to a left-to-right state machine):

* Everything after the first EOS is ignored; BOS and PAD are ignored anywhere; ids outside
  ``[0, 4803)`` are invalid and discarded.
* A C1 token (C1geo, C1t or C1uv) sets the current c1 and forgets the current c2 (markers reset the
  sharing context). A C2 token sets c2. A C3 token completes a vertex ``(c1, c2, c3)`` if c1 is
  known and a C2 came after the latest C1; otherwise it is discarded.
* The first vertex completed after a C1t starts a new strip; after a C1uv, a new island and a new
  strip. A C1geo, or a C3/C2 reusing the shared prefix, continues the current strip. The first
  vertex of the sequence always opens strip 0 and island 0.
* Level tokens that end up in no completed vertex (superseded, orphaned, truncated) are discarded.
* Faces per strip (``v0 .. v_{n-1}``): tri mode ``(v_i, v_i+1, v_i+2)`` with odd faces' first two
  corners swapped; quad mode quads ``(v_2i, v_2i+1, v_2i+3, v_2i+2)`` and, when ``n`` is odd, a final
  triangle ``(v_n-3, v_n-2, v_n-1)``. Strips too short for a face contribute none.
* Vertices are welded per island (``weld="island"``) or globally (``weld="all"``) by quantized cell;
  faces with a repeated vertex after welding are dropped.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sato_jax.mesh import Mesh
from sato_jax.tokenizer import vocab
from sato_jax.tokenizer.orient import orient_faces
from sato_jax.tokenizer.quantize import cell_keys, codes_to_cells, dequantize, keys_to_cells

_CELL_BITS = 27  # packed cell keys are < 2**27


@dataclasses.dataclass
class DecodedMesh:
    """A decoded mesh.

    vertices:     (N, 3) float32 dequantized cell centres.
    cells:        (N, 3) int64 the quantized cells of `vertices`.
    faces:        (F, 4) int32 vertex ids; -1 in the last column for triangles. Winding is
                  consistent within a strip only; see `to_mesh(repair=True)` / `orient_faces`.
    face_island:  (F,) int32 island id (0, 1, ... in sequence order).
    face_strip:   (F,) int32 strip id (0, 1, ... in sequence order), over strips that gave faces.
    tokens_ignored:     BOS/PAD tokens before the first EOS.
    tokens_after_eos:   tokens after the first EOS (not read).
    tokens_invalid:     ids outside the vocabulary, discarded.
    tokens_unused:      level tokens that completed no vertex, discarded.
    num_decoded_vertices: vertices completed before welding.
    strips_dropped:     strips too short to give a face.
    faces_dropped_degenerate: faces with a repeated vertex after welding.
    """

    vertices: np.ndarray
    cells: np.ndarray
    faces: np.ndarray
    face_island: np.ndarray
    face_strip: np.ndarray
    tokens_ignored: int = 0
    tokens_after_eos: int = 0
    tokens_invalid: int = 0
    tokens_unused: int = 0
    num_decoded_vertices: int = 0
    strips_dropped: int = 0
    faces_dropped_degenerate: int = 0

    @property
    def tokens_discarded(self) -> int:
        """Invalid plus unused tokens."""
        return self.tokens_invalid + self.tokens_unused

    def to_mesh(self, repair: bool = True) -> Mesh:
        """As a `Mesh` (float64 vertices, int64 faces, face_island). With ``repair`` faces are
        re-wound consistently per connected component (connectivity by quantized position, so UV
        seams do not split components) and outward on closed components (`orient_faces`)."""
        faces = self.faces.astype(np.int64)
        if repair and len(faces):
            faces = orient_faces(faces, self.vertices.astype(np.float64), cell_keys(self.cells))
        return Mesh(self.vertices.astype(np.float64), faces, self.face_island.astype(np.int64))


def _as_int_array(tokens) -> np.ndarray:
    """Any token container → (T,) int64; entries that are not integers in int64 range become -1.

    An iterator or generator is read as the sequence it yields (NumPy would make it one object).
    Arrays of more than one dimension are read in row-major order as one sequence, so a (1, T)
    batch of one is that row; decode a (B, T) batch row by row.
    """
    if not hasattr(tokens, "__len__") and not hasattr(tokens, "__array__") and hasattr(tokens, "__iter__"):
        try:
            tokens = list(tokens)
        except Exception:  # noqa: BLE001 - "never raises": an iterator that fails decodes to nothing
            return np.zeros(0, np.int64)
    # NumPy reads [True, 5] as [1, 5]: a list holding a bool takes the per-entry path (bool: invalid)
    has_bool = isinstance(tokens, (list, tuple)) and any(isinstance(x, (bool, np.bool_)) for x in tokens)
    if not has_bool:
        try:
            arr = np.asarray(tokens)
            if arr.dtype.kind in "iu":  # not bool: True / False are no token ids (counted invalid below)
                if arr.dtype == np.uint64:
                    return (
                        np.where(arr < vocab.VOCAB_SIZE, arr, vocab.VOCAB_SIZE).astype(np.int64).reshape(-1)
                    )
                return arr.astype(np.int64).reshape(-1)
        except (ValueError, TypeError, OverflowError):
            pass
    try:
        items = list(np.asarray(tokens, dtype=object).reshape(-1))
    except Exception:  # noqa: BLE001 - "never raises": an unreadable container decodes to nothing
        return np.zeros(0, np.int64)
    out = []
    for x in items:
        ok = isinstance(x, (int, np.integer)) and not isinstance(x, bool) and 0 <= x < vocab.VOCAB_SIZE
        out.append(int(x) if ok else -1)
    return np.asarray(out, np.int64)


def _empty(**counts) -> DecodedMesh:
    return DecodedMesh(
        vertices=np.zeros((0, 3), np.float32),
        cells=np.zeros((0, 3), np.int64),
        faces=np.zeros((0, 4), np.int32),
        face_island=np.zeros(0, np.int32),
        face_strip=np.zeros(0, np.int32),
        **counts,
    )


def decode_vertices(tokens):
    """Token sequence → completed vertices and their strip/island structure.

    Returns (cells (V, 3) int64, strip_start (V,) bool, island_start (V,) bool, counts dict).
    """
    t = _as_int_array(tokens)
    eos = np.flatnonzero(t == vocab.EOS)
    after_eos = 0
    if len(eos):
        after_eos = len(t) - int(eos[0]) - 1
        t = t[: eos[0]]
    ignored = (t == vocab.BOS) | (t == vocab.PAD)
    level = (t >= 0) & (t < vocab.NUM_LEVEL_TOKENS)
    counts = {
        "tokens_ignored": int(ignored.sum()),
        "tokens_after_eos": after_eos,
        "tokens_invalid": int((~ignored & ~level).sum()),
    }
    t = t[level]
    n = len(t)
    pos = np.arange(n)
    is_c1 = t < vocab.C2_OFFSET
    is_c2 = (t >= vocab.C2_OFFSET) & (t < vocab.C3_OFFSET)
    is_c3 = t >= vocab.C3_OFFSET
    last_c1 = np.maximum.accumulate(np.where(is_c1, pos, -1)) if n else pos
    last_c2 = np.maximum.accumulate(np.where(is_c2, pos, -1)) if n else pos
    complete = is_c3 & (last_c1 >= 0) & (last_c2 > last_c1)
    at = np.flatnonzero(complete)
    src1, src2 = last_c1[at], last_c2[at]
    used = len(at) + len(np.unique(src1)) + len(np.unique(src2))
    counts["tokens_unused"] = n - used
    c1_tok = t[src1]
    cells = codes_to_cells(c1_tok % vocab.NUM_C1, t[src2] - vocab.C2_OFFSET, t[at] - vocab.C3_OFFSET)
    first_use = np.ones(len(at), bool)
    first_use[1:] = src1[1:] != src1[:-1]
    kind = c1_tok // vocab.NUM_C1  # 0 geo, 1 strip transition, 2 UV island
    strip_start = first_use & (kind >= 1)
    island_start = first_use & (kind == 2)
    if len(at):
        strip_start[0] = island_start[0] = True
    return cells, strip_start, island_start, counts


def _strip_faces(strip_id: np.ndarray, local: np.ndarray, strip_last: np.ndarray, mode: str):
    """Face corner positions (into the vertex list) per SPEC §2.3 decoding.

    strip_id, local, strip_last: (V,) strip of each vertex, its index in the strip, and the index
    (into the vertex list) of its strip's last vertex. Returns ((F, 4) int64 positions, -1 padded;
    (F,) int64 position of each face's first strip vertex)."""
    n = len(strip_id)
    k = np.arange(n)
    if mode == "tri":
        at = k[: max(n - 2, 0)]
        at = at[strip_id[at] == strip_id[at + 2]]
        odd = (local[at] & 1).astype(bool)
        a, b = np.where(odd, at + 1, at), np.where(odd, at, at + 1)
        return np.stack([a, b, at + 2, np.full(len(at), -1)], axis=1), at
    even = (local & 1) == 0
    quad = even & (k + 3 <= strip_last)
    tri = even & (k + 2 == strip_last)
    at = np.flatnonzero(quad | tri)
    last = np.where(quad[at], at + 2, -1)
    third = np.where(quad[at], at + 3, at + 2)
    return np.stack([at, at + 1, third, last], axis=1), at


def decode(tokens, *, mode: str = "tri", weld: str = "island") -> DecodedMesh:
    """Decode any integer sequence into a `DecodedMesh`; never raises (see the module docstring).

    mode: "tri" or "quad"; weld: "island" or "all". "Never raises" is the tokens' promise: a mode or
    weld outside those is a caller's typo (``mode="quads"`` would have decoded quads as triangles)
    and raises ValueError.
    """
    if mode not in ("tri", "quad"):
        raise ValueError(f"decode mode must be 'tri' or 'quad', got {mode!r}")
    if weld not in ("island", "all"):
        raise ValueError(f"decode weld must be 'island' or 'all', got {weld!r}")
    cells, strip_start, island_start, counts = decode_vertices(tokens)
    n = len(cells)
    if n == 0:
        return _empty(**counts)
    strip_id = np.cumsum(strip_start) - 1
    island_id = np.cumsum(island_start) - 1
    first_pos = np.flatnonzero(strip_start)
    local = np.arange(n) - first_pos[strip_id]
    last_pos = np.append(first_pos[1:], n) - 1
    corners, at = _strip_faces(strip_id, local, last_pos[strip_id], mode)

    keys = cell_keys(cells)
    weld_key = keys if weld == "all" else (island_id << _CELL_BITS) | keys
    uniq, inverse = np.unique(weld_key, return_inverse=True)
    inverse = inverse.reshape(-1)
    faces = np.where(corners >= 0, inverse[np.maximum(corners, 0)], -1)
    tri3 = faces[:, :3]
    distinct = (tri3[:, 0] != tri3[:, 1]) & (tri3[:, 1] != tri3[:, 2]) & (tri3[:, 0] != tri3[:, 2])
    quad = faces[:, 3] >= 0
    q_ok = (faces[:, 3] != faces[:, 0]) & (faces[:, 3] != faces[:, 1]) & (faces[:, 3] != faces[:, 2])
    keep = distinct & (~quad | q_ok)
    faces, at = faces[keep], at[keep]

    face_strip_raw = strip_id[at]
    strips_with_faces = np.unique(strip_id[corners[:, 0]]) if len(corners) else np.zeros(0, np.int64)
    _, face_strip = np.unique(face_strip_raw, return_inverse=True)
    _, face_island = np.unique(island_id[at], return_inverse=True)
    out_cells = keys_to_cells(uniq & ((1 << _CELL_BITS) - 1))
    return DecodedMesh(
        vertices=dequantize(out_cells),
        cells=out_cells,
        faces=faces.astype(np.int32),
        face_island=face_island.reshape(-1).astype(np.int32),
        face_strip=face_strip.reshape(-1).astype(np.int32),
        num_decoded_vertices=n,
        strips_dropped=int(len(first_pos) - len(strips_with_faces)),
        faces_dropped_degenerate=int((~keep).sum()),
        **counts,
    )
