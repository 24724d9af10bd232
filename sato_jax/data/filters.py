"""Dataset filters of the paper (Sec. 4.4.2): merge duplicate vertices, then reject by reason.

Order: non-finite / bad indices / empty → merge duplicate vertices (and drop unreferenced
ones) → non-manifold → face count → vertex/face ratio → (UV configs) island count.
:func:`filter_mesh` never raises for a bad mesh; it returns the reason instead.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sato_jax.data.config import FilterConfig
from sato_jax.mesh import Mesh, MeshLoadError

# Every reason a mesh can be rejected for, in the order the checks run.
REJECT_REASONS: tuple[str, ...] = (
    "unreadable",  # the file could not be loaded (MeshLoadError); set by the caller (load_reject_reason)
    "non_finite",  # NaN / inf vertex coordinates
    "bad_indices",  # a face refers to a vertex that does not exist
    "empty",  # no faces
    "non_manifold",  # an edge used by more than two face sides
    "too_few_faces",
    "too_many_faces",
    "vertex_face_ratio",
    "no_uv_islands",  # UV config but the mesh carries no islands
    "too_few_islands",
    "too_many_islands",
    "process_error",  # tokenization / sampling failed on a mesh that passed (a bug; counted)
)


def load_reject_reason(err: Exception) -> str:
    """The reason a mesh that failed to load counts under: the reader's own finding where it is one
    of the filters' (no faces, NaN / inf coordinates, a face past the vertices), else "unreadable"."""
    kind = err.kind if isinstance(err, MeshLoadError) else "unreadable"
    return kind if kind in REJECT_REASONS else "unreadable"


@dataclasses.dataclass(frozen=True)
class FilterResult:
    """``mesh``: the cleaned mesh (duplicates merged) when accepted, else None; ``reason`` None when accepted."""

    mesh: Mesh | None
    reason: str | None
    detail: str = ""

    @property
    def accepted(self) -> bool:
        return self.reason is None


def merge_duplicate_vertices(mesh: Mesh, tolerance: float = 1e-8) -> Mesh:
    """Weld vertices closer than ``tolerance`` × (bbox longest side) and drop unreferenced ones.

    Positions are snapped to a grid of that pitch, so merging is transitive and order-free;
    the kept position is the first occurrence and merged vertices keep their input order.
    Faces keep their order and corner order (degenerate faces are left to the tokenizer).
    """
    verts = np.asarray(mesh.vertices, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    if len(verts) == 0:
        return mesh
    used = np.zeros(len(verts), bool)
    used[faces[faces >= 0]] = True
    used_idx = np.flatnonzero(used)
    if len(used_idx) == 0:
        return Mesh(vertices=verts[:0], faces=faces, face_island=mesh.face_island)
    kept = verts[used_idx]
    extent = float(np.max(kept.max(0) - kept.min(0)))
    pitch = tolerance * extent
    keys = np.round(kept / pitch).astype(np.int64) if pitch > 0 else kept
    # Group equal key rows with a lexsort (much faster than np.unique(axis=0)); group id = rank
    # of its first member in input order, so merged vertices keep their input order.
    order = np.lexsort(keys.T[::-1])
    sorted_keys = keys[order]
    new_group = np.ones(len(order), bool)
    new_group[1:] = np.any(sorted_keys[1:] != sorted_keys[:-1], axis=1)
    group_of_sorted = np.cumsum(new_group) - 1
    first_member = np.minimum.reduceat(order, np.flatnonzero(new_group))
    rank = np.empty(len(first_member), np.int64)
    rank[np.argsort(first_member)] = np.arange(len(first_member))
    group = np.empty(len(order), np.int64)
    group[order] = rank[group_of_sorted]
    remap = np.full(len(verts), -1, np.int64)
    remap[used_idx] = group
    new_faces = np.where(faces >= 0, remap[np.maximum(faces, 0)], -1)
    return Mesh(vertices=kept[np.sort(first_member)], faces=new_faces, face_island=mesh.face_island)


def face_sides(faces: np.ndarray) -> np.ndarray:
    """(S, 2) undirected edges (min, max) of every face side, degenerate sides removed."""
    faces = np.asarray(faces, np.int64)
    corners = np.where(faces >= 0, faces, faces[:, :1])  # a triangle's pad repeats v0 → degenerate side
    nxt = np.roll(corners, -1, axis=1)
    keep = corners != nxt
    return np.stack([np.minimum(corners, nxt)[keep], np.maximum(corners, nxt)[keep]], axis=1)


def non_manifold_edge_count(faces: np.ndarray) -> int:
    """Number of distinct edges used by more than two face sides."""
    sides = face_sides(faces)
    if len(sides) == 0:
        return 0
    keys = sides[:, 0] * (int(sides.max()) + 1) + sides[:, 1]  # one int64 per edge: 1-D unique is fast
    _, counts = np.unique(keys, return_counts=True)
    return int((counts > 2).sum())


def face_count(faces: np.ndarray, unit: str = "triangles") -> int:
    """Faces as stored (``"polygons"``) or after fan triangulation (``"triangles"``: quad = 2)."""
    faces = np.asarray(faces)
    if unit == "polygons":
        return int(len(faces))
    return int(len(faces) + (faces[:, 3] >= 0).sum()) if faces.shape[1] == 4 else int(len(faces))


def island_count(face_island: np.ndarray | None) -> int:
    return 0 if face_island is None else int(len(np.unique(face_island)))


def filter_mesh(mesh: Mesh, cfg: FilterConfig, *, uv: bool = False) -> FilterResult:
    """Apply the paper's filters to one mesh; returns the cleaned mesh or the first failing reason."""
    verts, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if not np.all(np.isfinite(verts)):
        return FilterResult(None, "non_finite", "vertex coordinates contain NaN or inf")
    if faces.size and (faces.max() >= len(verts) or (faces[:, :3] < 0).any()):
        return FilterResult(None, "bad_indices", f"face indices outside [0, {len(verts)})")
    if len(faces) == 0:
        return FilterResult(None, "empty", "the mesh has no faces")
    mesh = merge_duplicate_vertices(mesh, cfg.merge_tolerance)
    if cfg.reject_non_manifold:
        bad = non_manifold_edge_count(mesh.faces)
        if bad:
            return FilterResult(None, "non_manifold", f"{bad} edges are used by more than two faces")
    n = face_count(mesh.faces, cfg.count_faces_as)
    if n < cfg.min_faces:
        return FilterResult(None, "too_few_faces", f"{n} {cfg.count_faces_as} < {cfg.min_faces}")
    if n > cfg.max_faces:
        return FilterResult(None, "too_many_faces", f"{n} {cfg.count_faces_as} > {cfg.max_faces}")
    ratio = mesh.num_vertices / n
    if ratio > cfg.max_vertex_face_ratio:
        return FilterResult(None, "vertex_face_ratio", f"{ratio:.3f} > {cfg.max_vertex_face_ratio}")
    if uv:
        if mesh.face_island is None:
            return FilterResult(None, "no_uv_islands", "UV config but the mesh has no UV islands")
        k = island_count(mesh.face_island)
        if k < cfg.min_islands:
            return FilterResult(None, "too_few_islands", f"{k} islands < {cfg.min_islands}")
        if k > cfg.max_islands:
            return FilterResult(None, "too_many_islands", f"{k} islands > {cfg.max_islands}")
    return FilterResult(mesh, None)


def empty_counts() -> dict[str, int]:
    """Counts keyed by ``accepted`` and every reject reason, all zero."""
    return {r: 0 for r in ("accepted", *REJECT_REASONS)}


def add_counts(total: dict[str, int], more: dict[str, int]) -> dict[str, int]:
    """Key-wise sum (a new dict)."""
    out = dict(total)
    for key, value in more.items():
        out[key] = out.get(key, 0) + int(value)
    return out
