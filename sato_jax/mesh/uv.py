"""UV parameterization shared by the mesh writers and evaluation: per-island LSCM charts packed
without overlap into [0, 1]^2, and UV islands recovered from per-vertex UVs.

- `lscm_chart`: least-squares conformal map (Lévy et al. 2002; Blender's "Conformal" unwrap) of one
  triangle chart, solved by libigl (`igl.lscm`): two far-apart vertices pinned, direct solve.
- `shelf_pack`: charts laid out on shelves in non-overlapping boxes, scaled uniformly into [0, 1]^2.
- `parameterize`: one LSCM chart per edge-connected piece of each island (an island need not be
  edge-connected), each scaled to its 3-D area so charts share a texel density, then shelf-packed.
  Returns per-corner UV indices, so quads keep their 4 corners.
- `islands_from_vertex_uvs`: formats with per-vertex UVs (GLB, PLY) split vertices at seams (and
  for normals, and per primitive); join faces across an edge where both corners share the welded
  position and the UV, unless the two vertices also agree in everything else the file records
  (then the source had two vertices there) — the OBJ rule (shared position and vt index) applied
  to split vertices.

libigl and trimesh are imported where used, so `import sato_jax.mesh` stays NumPy-only.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sato_jax.mesh.topology import face_components, half_edges
from sato_jax.mesh.triangulate import triangulate_faces


@dataclasses.dataclass(frozen=True)
class UVLayout:
    """Per-corner UVs of a polygon mesh.

    uvs:       (M, 2) float64 texture coordinates in [0, 1]^2.
    faces_uv:  (F, 4) int64 indices into `uvs` per face corner, -1 where the face has no 4th corner.
    face_chart: (F,) int64 chart of each face (one per edge-connected piece of an island).
    num_charts: number of charts.
    """

    uvs: np.ndarray
    faces_uv: np.ndarray
    face_chart: np.ndarray
    num_charts: int


def _pins(vertices: np.ndarray) -> tuple[int, int]:
    """Two far-apart vertices: the extremes along the chart's longest bounding-box axis."""
    axis = int(np.argmax(np.ptp(vertices, axis=0)))
    return int(np.argmin(vertices[:, axis])), int(np.argmax(vertices[:, axis]))


def planar_projection(vertices: np.ndarray) -> np.ndarray:
    """(N, 3) → (N, 2): coordinates in the best-fit plane (the two main principal axes)."""
    centred = np.asarray(vertices, np.float64) - np.mean(vertices, axis=0)
    _, _, axes = np.linalg.svd(centred, full_matrices=False)
    return centred @ axes[:2].T


def _igl_lscm(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray | None:
    """igl.lscm pinned at two far-apart vertices (at their 3-D distance) → (N, 2), or None when
    libigl's solve fails or is not finite."""
    import igl

    pin_a, pin_b = _pins(vertices)
    if pin_a == pin_b:
        return np.zeros((len(vertices), 2))
    pinned_val = np.array([[0.0, 0.0], [np.linalg.norm(vertices[pin_b] - vertices[pin_a]), 0.0]])
    try:
        uv, _ = igl.lscm(vertices, triangles, np.array([pin_a, pin_b], dtype=np.int64), pinned_val)
    except RuntimeError:  # "igl::lscm failed": a singular system
        return None
    uv = np.asarray(uv, dtype=np.float64)
    return uv if uv.shape == (len(vertices), 2) and np.all(np.isfinite(uv)) else None


def _lscm_connected(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """LSCM of one vertex-connected, fully referenced, non-degenerate chart → (N, 2) UVs.

    The system is singular when parts of the chart meet only at a vertex (a bowtie: each part
    keeps its own similarity freedom), e.g. after zero-area triangles were dropped. Then each
    edge-connected part is solved on its own and laid beside the previous one along u (a shared
    vertex keeps the UV of the last part); a part libigl still cannot solve is projected onto its
    best-fit plane, so a layout always exists."""
    uv = _igl_lscm(vertices, triangles)
    if uv is not None:
        return uv
    part = face_components(triangles, "edge")
    if part.max() == 0:
        return planar_projection(vertices)
    uv = np.zeros((len(vertices), 2))
    u_offset = 0.0
    for k in range(int(part.max()) + 1):
        used, local = np.unique(triangles[part == k], return_inverse=True)
        sub = np.ascontiguousarray(vertices[used])
        got = _igl_lscm(sub, np.ascontiguousarray(local.reshape(-1, 3)))
        got = planar_projection(sub) if got is None else got
        got = got - got.min(axis=0) + np.array([u_offset, 0.0])
        u_offset = float(got[:, 0].max()) * 1.05 + 1e-9
        uv[used] = got
    return uv


def lscm_chart(vertices: np.ndarray, triangles: np.ndarray, connected: bool = False) -> np.ndarray:
    """Conformally flatten one chart with libigl's LSCM.

    vertices: (N, 3) float; triangles: (T, 3) int, consistently wound. Degenerate triangles
    are dropped first. libigl needs a connected system with every vertex referenced (else
    it is singular), so each connected piece of the remaining triangles is solved on its
    own, pinned at two far-apart vertices at their 3-D distance (results at 3-D scale), and
    pieces are laid side by side along u. Vertices touching only degenerate triangles get
    UV (0, 0). Returns (N, 2) float64 UVs. connected=True promises that the triangles are
    connected and reference every vertex: when no triangle is degenerate the piece search is
    skipped (the common case in `parameterize`, whose charts are edge-connected).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    n = len(vertices)
    uv = np.zeros((n, 2))
    if n < 3 or len(triangles) == 0:
        return uv
    corners = vertices[triangles]
    double_area = np.linalg.norm(
        np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1
    )
    keep = double_area > 1e-14 * max(double_area.max(initial=0.0), 1e-300)
    if connected and keep.all():
        return _lscm_connected(np.ascontiguousarray(vertices), np.ascontiguousarray(triangles))
    triangles = triangles[keep]
    if len(triangles) == 0:
        return uv
    triangle_piece = face_components(triangles, "vertex")
    # Pieces are laid out in the order of their lowest vertex id (pieces share no vertex).
    lowest = np.full(int(triangle_piece.max()) + 1, n)
    np.minimum.at(lowest, triangle_piece, triangles.min(axis=1))
    u_offset = 0.0
    for piece in np.argsort(lowest):
        piece_tris = triangles[triangle_piece == piece]
        used, local = np.unique(piece_tris, return_inverse=True)
        piece_uv = _lscm_connected(
            np.ascontiguousarray(vertices[used]), np.ascontiguousarray(local.reshape(-1, 3))
        )
        piece_uv = piece_uv - piece_uv.min(axis=0) + np.array([u_offset, 0.0])
        u_offset = float(piece_uv[:, 0].max()) * 1.05 + 1e-9
        uv[used] = piece_uv
    return uv


def shelf_pack(chart_uvs: list[np.ndarray], padding: float = 0.01) -> list[np.ndarray]:
    """Translate charts (each (N_i, 2) float, mutually to scale) into non-overlapping bounding
    boxes on shelves, then scale everything uniformly into [0, 1]^2. Returns new (N_i, 2) arrays."""
    if not chart_uvs:
        return []
    lows = [uv.min(axis=0) if len(uv) else np.zeros(2) for uv in chart_uvs]
    sizes = np.array([(uv.max(axis=0) - lo) if len(uv) else np.zeros(2) for uv, lo in zip(chart_uvs, lows)])
    pad = padding * max(float(np.sqrt(np.sum(sizes[:, 0] * sizes[:, 1]))), 1e-12)
    width = max(float(np.sqrt(np.sum((sizes[:, 0] + pad) * (sizes[:, 1] + pad)))), float(sizes[:, 0].max()))
    order = np.argsort(-sizes[:, 1], kind="stable")
    offsets = np.zeros((len(chart_uvs), 2))
    x = y = shelf_height = 0.0
    for k in order:
        if x > 0 and x + sizes[k, 0] > width:
            x, y, shelf_height = 0.0, y + shelf_height + pad, 0.0
        offsets[k] = (x, y)
        x += sizes[k, 0] + pad
        shelf_height = max(shelf_height, sizes[k, 1])
    placed = [uv - lo + off for uv, lo, off in zip(chart_uvs, lows, offsets)]
    extent = max(float(max(p.max() for p in placed if len(p))), 1e-300)
    return [p / extent for p in placed]


def island_pieces(faces, face_island) -> np.ndarray:
    """(F,) int64 chart id: the edge-connected pieces of each island (no piece crosses an island
    boundary), numbered by their first face. faces: (F, 4) int -1 padded; face_island: (F,) int."""
    faces = np.asarray(faces, np.int64)
    _, island_index = np.unique(np.asarray(face_island), return_inverse=True)
    stride = int(faces.max(initial=0)) + 1
    split = np.where(faces >= 0, faces + island_index.reshape(-1, 1) * stride, -1)
    return face_components(split, "edge")


def _consistently_wound(triangles: np.ndarray) -> bool:
    """Whether no directed edge is used twice (neighbours traverse shared edges oppositely)."""
    _, tail, head = half_edges(triangles)
    keys = tail * (int(max(tail.max(initial=0), head.max(initial=0))) + 1) + head
    return len(np.unique(keys)) == len(keys)


def parameterize(vertices, faces, face_island=None) -> UVLayout:
    """Unwrap and pack a mesh by its islands (module docstring) → `UVLayout`.

    vertices: (N, 3) float; faces: (F, 4) int -1 padded (quads kept: each corner gets the UV of
    its vertex in its chart); face_island: (F,) int or None (one island). Each chart's winding
    is made consistent first (trimesh), since a conformal map follows the triangles' orientation.
    Raises ValueError for faces out of range or non-finite vertices.
    """
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    if faces.ndim != 2 or faces.shape[1] != 4:
        raise ValueError(f"faces must be (F, 4), got shape {faces.shape}")
    if len(faces) and (faces.max() >= len(vertices) or faces[:, :3].min() < 0):
        raise ValueError(f"face indices must lie in [0, {len(vertices)}) (only a 4th corner may be -1)")
    if not np.all(np.isfinite(vertices)):
        raise ValueError("vertices contain NaN or infinite coordinates")
    if face_island is None:
        face_island = np.zeros(len(faces), np.int64)
    face_island = np.asarray(face_island)
    if face_island.shape != (len(faces),):
        raise ValueError(f"face_island must have shape ({len(faces)},), got {face_island.shape}")
    if len(faces) == 0:
        return UVLayout(np.zeros((0, 2)), np.zeros((0, 4), np.int64), np.zeros(0, np.int64), 0)
    chart = island_pieces(faces, face_island)
    triangles, triangle_face = triangulate_faces(faces)
    triangle_chart = chart[triangle_face]
    order = np.argsort(chart, kind="stable")
    bounds = np.searchsorted(chart[order], np.arange(int(chart.max()) + 2))
    tri_order = np.argsort(triangle_chart, kind="stable")
    tri_bounds = np.searchsorted(triangle_chart[tri_order], np.arange(int(chart.max()) + 2))
    chart_uvs, chart_used = [], []
    for c in range(int(chart.max()) + 1):
        chart_faces = faces[order[bounds[c] : bounds[c + 1]]]
        chart_tris = triangles[tri_order[tri_bounds[c] : tri_bounds[c + 1]]]
        used = np.unique(chart_faces[chart_faces >= 0])
        local = np.searchsorted(used, chart_tris)
        if not _consistently_wound(local):
            import trimesh  # only for charts whose winding needs repair

            fixed = trimesh.Trimesh(vertices[used], local.copy(), process=False)
            trimesh.repair.fix_winding(fixed)
            local = np.asarray(fixed.faces)
        uv = lscm_chart(vertices[used], local, connected=True)
        # LSCM is defined up to similarity: scale to 3-D area so packed charts share a density.
        p, q = vertices[used][local], uv[local]
        area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
        e1, e2 = q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]
        uv_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
        uv *= np.sqrt(area / uv_area) if uv_area > 0 else 1.0
        chart_uvs.append(uv)
        chart_used.append(used)
    packed = shelf_pack(chart_uvs)
    offsets = np.cumsum([0] + [len(u) for u in chart_used])
    faces_uv = np.full(faces.shape, -1, np.int64)
    for c, used in enumerate(chart_used):
        rows = order[bounds[c] : bounds[c + 1]]
        sub = faces[rows]
        faces_uv[rows] = np.where(sub >= 0, np.searchsorted(used, np.maximum(sub, 0)) + offsets[c], -1)
    return UVLayout(
        uvs=np.concatenate(packed).astype(np.float64),
        faces_uv=faces_uv,
        face_chart=chart,
        num_charts=len(packed),
    )


def weld_positions(vertices) -> tuple[np.ndarray, np.ndarray]:
    """Merge bit-identical positions, keeping first-occurrence order → (welded (K, 3) float64,
    (N,) int64 new index of each input vertex)."""
    vertices = np.asarray(vertices, np.float64)
    if len(vertices) == 0:
        return vertices.reshape(0, 3), np.zeros(0, np.int64)
    _, first, inverse = np.unique(vertices, axis=0, return_index=True, return_inverse=True)
    rank = np.empty(len(first), np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    new_index = rank[inverse.reshape(-1)]
    return vertices[np.sort(first)], new_index


def islands_from_vertex_uvs(faces, vertex_id, uvs, records) -> np.ndarray:
    """(F,) int64 island ids for a mesh whose vertices are split at UV seams (GLB, PLY).

    faces: (F, 3|4) int indices into the split vertices (-1 padded); vertex_id: (N,) int welded
    position id of each split vertex; uvs: (N, 2) float UV of each split vertex; records: (N,) int
    id of everything else the file records about a vertex (`io._vertex_records`: primitive, normal).
    Vertices with the same welded position and exact UV are one vertex when their records differ
    (the whole group, if it holds more than one record), else they stay apart; faces join across
    an edge whose two corners are one vertex each. Why: an indexing exporter writes a vertex twice
    only when something differs — a normal at a hard edge, another primitive — so twins alike in
    every record were two vertices in the source (makehuman_hair_bob01's coincident hair cards:
    34 islands in its OBJ). Position and UV alone cannot tell those twins from a seam split (a full
    weld gives the hair 23 islands; joining only across welded edges with two consistently
    oriented faces, 30), and indices alone over-split every vertex split for normals.
    """
    faces = np.asarray(faces, np.int64)
    if len(faces) == 0:
        return np.zeros(0, np.int64)
    key = np.concatenate([np.asarray(vertex_id, np.float64).reshape(-1, 1), np.asarray(uvs, np.float64)], 1)
    group = np.unique(key, axis=0, return_inverse=True)[1].reshape(-1)
    records = np.asarray(records, np.int64).reshape(-1)
    kinds = np.unique(np.stack([group, records], axis=1), axis=0)[:, 0]  # one row per (group, record)
    weld = np.bincount(kinds, minlength=len(key))[group] > 1
    corner = np.where(weld, group, len(key) + np.arange(len(key)))
    return face_components(np.where(faces >= 0, corner[np.maximum(faces, 0)], -1), "edge")


def face_islands_from_vertex_ids(faces, vertex_island) -> np.ndarray | None:
    """(F,) int64 island id of each face from a per-vertex island attribute (the writers' explicit
    ids), or None when some face's corners disagree (then the attribute is not an island id)."""
    faces = np.asarray(faces, np.int64)
    vertex_island = np.asarray(vertex_island).reshape(-1)
    if len(vertex_island) == 0 or not np.all(np.isfinite(vertex_island)):
        return None
    corner = np.where(faces >= 0, vertex_island[np.maximum(faces, 0)], np.nan)
    first = corner[:, 0]
    same = np.all((corner == first[:, None]) | np.isnan(corner), axis=1)
    if not np.all(same) or not np.all(first == np.round(first)):
        return None
    return first.astype(np.int64)


__all__ = [
    "UVLayout",
    "face_islands_from_vertex_ids",
    "island_pieces",
    "islands_from_vertex_uvs",
    "lscm_chart",
    "parameterize",
    "shelf_pack",
    "weld_positions",
]
