"""Quantize a mesh and clean it up for strip extraction (SPEC §2.1 clean-up, §2.3 face order).

Everything here is vectorized NumPy. The result, `CleanMesh`, is what the strip extractor walks:
vertices are renumbered by ascending cell key (so comparing vertex ids compares (z, y, x) keys), and
faces are listed in *seed order*: UV islands bottom-up, and within an island in face order.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

from sato_jax.mesh import triangulate_faces
from sato_jax.tokenizer.quantize import cell_keys, quantize

Mode = Literal["tri", "quad"]


@dataclasses.dataclass(frozen=True)
class CleanupReport:
    """How many vertices/faces each clean-up step of SPEC §2.1 touched.

    faces_in:                 input faces (polygons with 3 or 4 corners).
    vertices_in:              input vertices.
    vertices_merged:          input vertices that fell into an already-used quantized cell (step 1).
    faces_dropped_degenerate: faces with < 3 distinct corners after merging (step 2).
    faces_after_triangulation: faces after step 3 (tri mode splits every quad in two).
    faces_dropped_duplicate:  faces with the same vertex set as an earlier face (step 4).
    faces_encoded:            faces left for strip extraction.
    islands:                  UV islands with at least one face left (0 without UV mode).
    """

    faces_in: int
    vertices_in: int
    vertices_merged: int
    faces_dropped_degenerate: int
    faces_after_triangulation: int
    faces_dropped_duplicate: int
    faces_encoded: int
    islands: int

    @property
    def clean(self) -> bool:
        """True when no face was dropped and something is left to encode."""
        return (
            self.faces_dropped_degenerate == 0
            and self.faces_dropped_duplicate == 0
            and self.faces_encoded > 0
        )


@dataclasses.dataclass(frozen=True)
class CleanMesh:
    """A quantized, cleaned mesh in seed order.

    keys:        (V,) int64 ascending unique cell keys (`quantize.cell_keys`); vertex id = position.
    faces:       (F, 4) int64 vertex ids, -1 in the last column for triangles (tri mode: all -1).
    face_island: (F,) int64 island rank (0, 1, ... bottom-up), or None without UV mode; faces are
                 sorted by it, and by face order within an island.
    report:      the clean-up counts.
    """

    keys: np.ndarray
    faces: np.ndarray
    face_island: np.ndarray | None
    report: CleanupReport


def check_faces(faces, num_vertices: int) -> np.ndarray:
    """Validate a face array → (F, 4) int64 with -1 padding. Raises ValueError naming the problem."""
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] not in (3, 4):
        raise ValueError(f"faces must have shape (F, 3) or (F, 4), got {f.shape}")
    if f.size and not np.issubdtype(f.dtype, np.integer):
        try:
            as_float = f.astype(np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(f"faces must hold integer vertex indices, got dtype {f.dtype}") from err
        if not (np.isfinite(as_float).all() and np.array_equal(as_float, np.round(as_float))):
            raise ValueError("faces must hold integer vertex indices (found NaN/inf or fractions)")
        f = as_float
    f = f.astype(np.int64)
    if f.shape[1] == 3:
        f = np.concatenate([f, np.full((len(f), 1), -1, np.int64)], axis=1)
    head, last = f[:, :3], f[:, 3]
    bad = (head < 0) | (head >= num_vertices)
    bad_last = (last < -1) | (last >= num_vertices)
    if bad.any() or bad_last.any():
        row = int(np.flatnonzero(bad.any(axis=1) | bad_last)[0])
        raise ValueError(
            f"faces row {row} = {f[row].tolist()} has an index outside [0, {num_vertices}) "
            "(only the 4th column may be -1, meaning a triangle)"
        )
    return f


def _drop_repeated_corners(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step 2: remove cyclically consecutive repeated corners; keep faces with 3 distinct corners.

    faces: (F, 4) int64 (-1 padded). Returns (faces (F', 4), kept (F',) source row indices).
    """
    is_quad = faces[:, 3] >= 0
    tri = faces[:, :3]
    tri_ok = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 2] != tri[:, 0])
    repeat = faces == np.roll(faces, -1, axis=1)  # corner i equals corner i+1 (cyclic); quads only
    n_repeat = repeat.sum(axis=1)
    diagonal_repeat = (faces[:, 0] == faces[:, 2]) | (faces[:, 1] == faces[:, 3])
    quad_ok = is_quad & (n_repeat == 0) & ~diagonal_repeat
    # One repeated pair in a quad leaves 3 corners that are pairwise adjacent, hence distinct.
    quad_to_tri = is_quad & (n_repeat == 1)
    out = faces.copy()
    if quad_to_tri.any():
        rows = faces[quad_to_tri]
        out[quad_to_tri, :3] = rows[~repeat[quad_to_tri]].reshape(-1, 3)
        out[quad_to_tri, 3] = -1
    keep = np.where(is_quad, quad_ok | quad_to_tri, tri_ok)
    return out[keep], np.flatnonzero(keep)


def _face_order_keys(faces: np.ndarray) -> np.ndarray:
    """(F, 4) faces → (F, 4) ascending-sorted vertex ids, triangles padded with -1 *after* the 3 ids.

    Lexicographic order of these rows is SPEC §2.3 face order (a triangle sorts before a quad
    whose three lowest vertices it shares, as a shorter tuple does)."""
    big = np.iinfo(np.int64).max
    s = np.sort(np.where(faces < 0, big, faces), axis=1)
    s[s == big] = -1
    return s


def prepare_mesh(vertices, faces, *, mode: Mode = "tri", face_island=None) -> CleanMesh:
    """Quantize, merge, clean, triangulate (as `mode` requires), deduplicate and order a mesh.

    vertices: (N, 3) float; faces: (F, 3) or (F, 4) int (-1 in the 4th column = triangle);
    face_island: (F,) int island labels (any values) for UV mode, or None.
    Raises ValueError naming the bad input (shape, NaN/inf, out-of-range index, bad mode).
    Zero faces (given or left) is not an error: the result has F = 0.
    """
    if mode not in ("tri", "quad"):
        raise ValueError(f"mode must be 'tri' or 'quad', got {mode!r}")
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"vertices must be numbers: {err}") from err
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must have shape (N, 3), got {v.shape}")
    f = check_faces(faces, len(v))
    n_faces_in = len(f)
    island = None
    if face_island is not None:
        island = np.asarray(face_island)
        if island.shape != (n_faces_in,):
            raise ValueError(f"face_island must have shape ({n_faces_in},), got {island.shape}")
        try:
            island = np.unique(island, return_inverse=True)[1].astype(np.int64).reshape(-1)
        except TypeError as err:  # labels that do not sort (e.g. None beside ints)
            raise ValueError(f"face_island labels must be comparable (ints or strings): {err}") from err

    if len(v) == 0 or n_faces_in == 0:
        if len(v) and not np.isfinite(v).all():
            raise ValueError("vertices contain NaN/inf")
        empty = CleanupReport(n_faces_in, len(v), 0, 0, 0, 0, 0, 0)
        return CleanMesh(np.zeros(0, np.int64), np.zeros((0, 4), np.int64), island, empty)

    # Step 1: merge vertices sharing a cell. np.unique sorts, so vertex id order = (z, y, x) order.
    keys, vid = np.unique(cell_keys(quantize(v)), return_inverse=True)
    vid = vid.reshape(-1)
    merged = np.where(f >= 0, vid[np.maximum(f, 0)], -1)

    # Step 2: degenerate corners.
    cleaned, kept = _drop_repeated_corners(merged)
    if island is not None:
        island = island[kept]

    # Step 3: triangulate as the mode requires (fan from the first corner).
    if mode == "tri":
        tris, src = triangulate_faces(cleaned)
        cleaned = np.concatenate([tris, np.full((len(tris), 1), -1, np.int64)], axis=1)
        if island is not None:
            island = island[src]
    n_after_tri = len(cleaned)

    # Step 4 + face order: one stable lexsort on the sorted vertex tuples; equal rows are adjacent
    # with the earliest input face first, so dropping "equal to previous" keeps the first.
    order_keys = _face_order_keys(cleaned)
    order = np.lexsort(order_keys.T[::-1])
    sorted_keys = order_keys[order]
    dup = np.zeros(len(order), bool)
    dup[1:] = (sorted_keys[1:] == sorted_keys[:-1]).all(axis=1)
    order = order[~dup]
    faces_out = cleaned[order]
    n_islands = 0
    if island is not None:
        island = island[order]
        # Islands bottom-up by lowest vertex key, ties by first face: the first face of an island in
        # face order holds its lowest vertex, so ranking islands by first face decides both.
        labels, first = np.unique(island, return_index=True)
        rank = np.empty(len(labels), np.int64)
        rank[np.argsort(first)] = np.arange(len(labels))
        island = rank[np.searchsorted(labels, island)]
        seed_order = np.argsort(island, kind="stable")
        faces_out, island = faces_out[seed_order], island[seed_order]
        n_islands = len(labels)

    report = CleanupReport(
        faces_in=n_faces_in,
        vertices_in=len(v),
        vertices_merged=len(v) - len(keys),
        faces_dropped_degenerate=n_faces_in - len(kept),
        faces_after_triangulation=n_after_tri,
        faces_dropped_duplicate=int(dup.sum()),
        faces_encoded=len(faces_out),
        islands=n_islands,
    )
    return CleanMesh(keys, faces_out, island, report)
