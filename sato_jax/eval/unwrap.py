"""Unwrap UV charts given per-face island ids (paper Sec. 4.2: the model predicts the partition,
a standard unwrapper computes the coordinates), and write the result as an OBJ with `vt`.

Backends:
- "lscm" (default): every edge-connected piece of an island is one chart, flattened by
  least-squares conformal maps (Blender's "Conformal" unwrap) and shelf-packed. One chart per
  island piece, so the distortion measures the given segmentation, nothing else.
- "xatlas": every island is its own xatlas mesh, so no chart crosses an island boundary, and
  chart growing is told to keep islands whole (`max_cost` huge). xatlas still cuts islands whose
  normals turn by more than its planarity limit (a hemisphere becomes ~4 charts), which lowers
  the distortion below what the segmentation itself gives; the chart count is reported.
- "bpy" (optional, when Blender's Python module is importable): seams on island boundaries, then
  Blender's angle-based unwrap, as in the paper.
Without island ids the whole mesh is one island (lscm) or xatlas segments it itself (xatlas).
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import os
import pathlib
import sys

import numpy as np

from sato_jax.eval.distortion import UVDistortion, uv_distortion
from sato_jax.mesh import Mesh, triangulate_faces
from sato_jax.mesh.uv import parameterize

BACKENDS = ("lscm", "xatlas", "bpy")
# Large enough that xatlas's chart-growing cost never stops a chart inside an island.
KEEP_ISLANDS_WHOLE_MAX_COST = 1e6


@dataclasses.dataclass
class UVUnwrap:
    """A triangulated UV layout of a mesh.

    triangles:       (T, 3) int64 vertex indices (the mesh's faces fan-triangulated).
    triangle_face:   (T,) int64 source face of each triangle.
    triangle_uv:     (T, 3) int64 indices into `uvs`, per corner.
    uvs:             (M, 2) float64 texture coordinates.
    triangle_island: (T,) int64 island id of each triangle.
    num_islands:     islands given (1 when the mesh had none).
    num_charts:      charts the unwrapper produced (>= num_islands when it had to cut).
    backend:         "lscm", "xatlas" or "bpy".
    """

    triangles: np.ndarray
    triangle_face: np.ndarray
    triangle_uv: np.ndarray
    uvs: np.ndarray
    triangle_island: np.ndarray
    num_islands: int
    num_charts: int
    backend: str


@contextlib.contextmanager
def blender_output_to_stderr():
    """Send what C code writes to file descriptor 1 to stderr for the duration of the block.

    Blender's C code prints to the process's stdout ("Unable to initialise audio" on import,
    "Warning: Unwrap failed to solve N of M island(s)" from the unwrap operator), which would break
    the JSON lines `evaluate --json` and the benchmarks print there. The C library's stdout buffer
    is flushed before fd 1 is restored, so nothing written in the block reaches stdout later.
    """
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        ctypes.CDLL(None).fflush(None)
        os.dup2(saved, 1)
        os.close(saved)


def bpy_available() -> bool:
    """Whether Blender's `bpy` module can be imported in this interpreter."""
    try:
        with blender_output_to_stderr():
            import bpy  # noqa: F401
    except ImportError:
        return False
    return True


def _validated(mesh: Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(faces) == 0:
        raise ValueError("mesh has no faces to unwrap")
    if faces.max() >= len(vertices) or faces[:, :3].min() < 0:
        raise ValueError(f"face indices must lie in [0, {len(vertices)}) (only a 4th corner may be -1)")
    if not np.all(np.isfinite(vertices)):
        raise ValueError("mesh vertices contain NaN or infinite coordinates")
    island = None
    if mesh.face_island is not None:
        island = np.asarray(mesh.face_island, dtype=np.int64)
        if island.shape != (len(faces),):
            raise ValueError(f"face_island must have shape ({len(faces)},), got {island.shape}")
    return vertices, faces, island


def _layout(
    backend: str,
    triangles: np.ndarray,
    triangle_face: np.ndarray,
    triangle_island: np.ndarray,
    charts: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    num_charts: int,
) -> UVUnwrap:
    """Join per-chart UV blocks into one layout. charts: (triangle ids (k,), their corners (k, 3)
    int indices into the chart's uv, uv (m, 2) float64), in order; the uv blocks are concatenated."""
    triangle_uv = np.empty_like(triangles)
    offset = 0
    for tri_idx, local, uv in charts:
        triangle_uv[tri_idx] = local + offset
        offset += len(uv)
    return UVUnwrap(
        triangles=triangles,
        triangle_face=triangle_face,
        triangle_uv=triangle_uv,
        uvs=np.concatenate([uv for _, _, uv in charts]),
        triangle_island=triangle_island,
        num_islands=len(np.unique(triangle_island)),
        num_charts=int(num_charts),
        backend=backend,
    )


def unwrap_lscm(mesh: Mesh) -> UVUnwrap:
    """One LSCM chart per edge-connected piece of each island, shelf-packed (module docstring):
    `sato_jax.mesh.uv.parameterize`, the same layout the mesh writers store.

    Each piece's winding is made consistent first (trimesh), since a conformal map follows the
    triangles' orientation; generated meshes only guarantee winding within a strip (SPEC §2.5).
    """
    vertices, faces, face_island = _validated(mesh)
    triangles, triangle_face = triangulate_faces(faces)
    if face_island is None:
        face_island = np.zeros(len(faces), dtype=np.int64)
    layout = parameterize(vertices, faces, face_island)
    triangle_uv = triangulate_faces(layout.faces_uv)[0]
    return UVUnwrap(
        triangles=triangles,
        triangle_face=triangle_face,
        triangle_uv=triangle_uv,
        uvs=layout.uvs,
        triangle_island=face_island[triangle_face],
        num_islands=len(np.unique(face_island)),
        num_charts=layout.num_charts,
        backend="lscm",
    )


def unwrap_xatlas(mesh: Mesh, max_cost: float = KEEP_ISLANDS_WHOLE_MAX_COST) -> UVUnwrap:
    """Unwrap each island of `mesh` as a separate xatlas mesh (module docstring)."""
    import xatlas

    vertices, faces, face_island = _validated(mesh)
    triangles, triangle_face = triangulate_faces(faces)
    keep_whole = face_island is not None
    triangle_island = face_island[triangle_face] if keep_whole else np.zeros(len(triangles), np.int64)
    island_ids = np.unique(triangle_island)

    atlas = xatlas.Atlas()
    island_parts = []
    for island in island_ids:
        tri_idx = np.flatnonzero(triangle_island == island)
        used, local = np.unique(triangles[tri_idx], return_inverse=True)
        island_parts.append((tri_idx, used))
        atlas.add_mesh(vertices[used].astype(np.float32), local.reshape(-1, 3).astype(np.uint32))
    chart_options = xatlas.ChartOptions()
    if keep_whole:
        chart_options.max_cost = max_cost
    pack_options = xatlas.PackOptions()
    pack_options.padding = 1
    atlas.generate(chart_options=chart_options, pack_options=pack_options)

    charts, num_charts = [], 0
    for mesh_index, (tri_idx, _used) in enumerate(island_parts):
        _vmapping, indices, uvs = atlas.get_mesh(mesh_index)
        if len(indices) != len(tri_idx):
            raise RuntimeError(f"xatlas returned {len(indices)} triangles for an island of {len(tri_idx)}")
        charts.append((tri_idx, indices.astype(np.int64), np.asarray(uvs, dtype=np.float64)))
        num_charts += atlas.get_mesh_chart_count(mesh_index)
    return _layout("xatlas", triangles, triangle_face, triangle_island, charts, num_charts)


def unwrap_bpy(mesh: Mesh) -> UVUnwrap:  # pragma: no cover - needs Blender's bpy module
    """Blender angle-based unwrap with seams on island boundaries (requires `bpy`)."""
    with blender_output_to_stderr():
        return _unwrap_bpy(mesh)


def _unwrap_bpy(mesh: Mesh) -> UVUnwrap:  # pragma: no cover - needs Blender's bpy module
    import bmesh
    import bpy

    vertices, faces, face_island = _validated(mesh)
    if face_island is None:
        face_island = np.zeros(len(faces), dtype=np.int64)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    polygons = [[int(v) for v in face if v >= 0] for face in faces]
    data = bpy.data.meshes.new("sato_unwrap")
    data.from_pydata(vertices.tolist(), [], polygons)
    data.update()
    obj = bpy.data.objects.new("sato_unwrap", data)
    bpy.context.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    bm = bmesh.new()
    bm.from_mesh(data)
    for edge in bm.edges:
        linked = [f.index for f in edge.link_faces]
        edge.seam = len({int(face_island[i]) for i in linked}) > 1
    bm.to_mesh(data)
    bm.free()
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.uv.unwrap(method="ANGLE_BASED", margin=0.001)
    bpy.ops.object.mode_set(mode="OBJECT")
    loop_uv = np.array([loop.uv[:] for loop in data.uv_layers.active.data], dtype=np.float64)
    face_uv = np.full(faces.shape, -1, dtype=np.int64)
    for poly in data.polygons:
        face_uv[poly.index, : poly.loop_total] = np.arange(poly.loop_start, poly.loop_start + poly.loop_total)
    triangles, triangle_face = triangulate_faces(faces)
    charts = [(np.arange(len(triangles)), triangulate_faces(face_uv)[0], loop_uv)]
    num_charts = len(np.unique(face_island))
    return _layout("bpy", triangles, triangle_face, face_island[triangle_face], charts, num_charts)


def unwrap(mesh: Mesh, backend: str = "lscm") -> UVUnwrap:
    """Unwrap `mesh` by its `face_island` ids with the named backend ("lscm", "xatlas", "bpy" or
    "auto": bpy when importable, else lscm). Raises ValueError for an unknown backend or unusable mesh."""
    if backend == "auto":
        backend = "bpy" if bpy_available() else "lscm"
    if backend == "lscm":
        return unwrap_lscm(mesh)
    if backend == "xatlas":
        return unwrap_xatlas(mesh)
    if backend == "bpy":
        if not bpy_available():
            raise ValueError("UV backend 'bpy' requested but Blender's bpy module is not importable")
        return unwrap_bpy(mesh)
    raise ValueError(f"unknown UV backend {backend!r}; choose from {BACKENDS + ('auto',)}")


def unwrap_distortion(mesh: Mesh, layout: UVUnwrap) -> UVDistortion:
    """Table 7 distortion of an unwrapped layout (per-island normalization, area-weighted medians)."""
    return uv_distortion(
        mesh.vertices, layout.triangles, layout.uvs, layout.triangle_uv, layout.triangle_island
    )


def _obj_faces(layout: UVUnwrap) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """(vertex ids, uv ids, island) per OBJ face: a quad's two fan triangles are merged back into
    the quad when they share the UVs of their common diagonal, else written as two triangles."""
    out = []
    tris, tuv, src = layout.triangles, layout.triangle_uv, layout.triangle_face
    i = 0
    while i < len(tris):
        pair = i + 1 < len(tris) and src[i + 1] == src[i]
        if pair and tuv[i, 0] == tuv[i + 1, 0] and tuv[i, 2] == tuv[i + 1, 1]:
            verts = np.array([tris[i, 0], tris[i, 1], tris[i, 2], tris[i + 1, 2]])
            uvs = np.array([tuv[i, 0], tuv[i, 1], tuv[i, 2], tuv[i + 1, 2]])
            out.append((verts, uvs, int(layout.triangle_island[i])))
            i += 2
            continue
        out.append((tris[i], tuv[i], int(layout.triangle_island[i])))
        i += 1
    return out


def write_uv_obj(path: str | pathlib.Path, vertices: np.ndarray, layout: UVUnwrap) -> pathlib.Path:
    """Write `vertices` with the layout's UVs as an OBJ: `v`, `vt`, one `g island_<id>` group per
    island and `f v/vt` faces (1-based). Quads stay quads unless a seam splits their diagonal."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    faces = _obj_faces(layout)
    order = sorted(range(len(faces)), key=lambda k: faces[k][2])
    lines = [
        f"# sato_jax UV unwrap ({layout.backend}): {layout.num_islands} islands, {layout.num_charts} charts"
    ]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in np.asarray(vertices, dtype=np.float64)]
    lines += [f"vt {u:.9g} {v:.9g}" for u, v in layout.uvs]
    current = None
    for k in order:
        verts, uvs, island = faces[k]
        if island != current:
            lines.append(f"g island_{island}")
            current = island
        lines.append("f " + " ".join(f"{v + 1}/{t + 1}" for v, t in zip(verts, uvs)))
    path.write_text("\n".join(lines) + "\n")
    return path
