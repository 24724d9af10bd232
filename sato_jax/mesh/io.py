"""Mesh files by suffix: `load_mesh` (OBJ through `sato_jax.mesh.obj`, trimesh for the rest) and
`write_mesh` (OBJ with quads and island groups, GLB, PLY).

OBJ keeps triangles and quads as they are (larger polygons are fan-triangulated from their first
corner) and derives UV islands from the per-corner ``vt`` indices; GLB/GLTF/PLY/STL/OFF go through
trimesh (triangles; islands from island ids or per-vertex UVs), with glTF's Y-up converted to Z-up
(and back on writing).
Any reading failure raises `MeshLoadError` naming the file and the reason.
"""

from __future__ import annotations

import os
import pathlib

import numpy as np

from sato_jax.mesh.obj import island_ids_from_groups, read_obj
from sato_jax.mesh.topology import uv_islands
from sato_jax.mesh.triangulate import triangulate_faces
from sato_jax.mesh.types import Mesh, MeshLoadError
from sato_jax.mesh.uv import (
    face_islands_from_vertex_ids,
    islands_from_vertex_uvs,
    parameterize,
    weld_positions,
)

TRIMESH_SUFFIXES = (".glb", ".gltf", ".ply", ".stl", ".off")
MESH_SUFFIXES = (".obj",) + TRIMESH_SUFFIXES  # what load_mesh reads
OUTPUT_SUFFIXES = (".obj", ".glb", ".ply")  # what write_mesh writes
_Y_UP_SUFFIXES = (".glb", ".gltf")


ISLAND_MODES = ("auto", "ids", "uv")  # load_mesh's `islands`: which island source it may use
ISLAND_ATTRIBUTE = "_ISLAND"  # GLB per-vertex island id (glTF custom attributes start with "_")
PLY_ISLAND_PROPERTY = "island"  # PLY per-vertex island id


def load_mesh(path, *, uvs: bool = False, islands: str = "auto") -> Mesh:
    """Read a mesh file → `Mesh` (vertices (N, 3) float64, faces (F, 4) int64 -1 padded,
    face_island (F,) int64 or None, island_source "ids" / "uv" / None; skipped_faces / first_skip:
    OBJ face records skipped as malformed).

    Islands: explicit ids written with the file first (OBJ ``g island_K`` groups on every face; a
    GLB ``_ISLAND`` / PLY ``island`` per-vertex attribute), else UV connectivity (OBJ: edges whose
    corners share position and vt index; GLB/glTF/PLY, whose vertices are split at seams: positions
    welded for the geometry, edges joined where both corners also share the UV value, except
    between coincident twins alike in normal and primitive: see `islands_from_vertex_uvs`).
    islands="ids" / "uv" uses only that source. uvs=True also fills `Mesh.uvs` / `faces_uv`
    (triangulated for non-OBJ formats). Raises MeshLoadError (file + reason) for a
    missing/unreadable file, an unknown suffix, a malformed vertex (with its line), NaN/inf
    coordinates or a mesh with no usable face.
    """
    path = pathlib.Path(path)
    suffix = path.suffix.lower()
    if islands not in ISLAND_MODES:
        raise ValueError(f"islands must be one of {ISLAND_MODES}, got {islands!r}")
    if not path.is_file():
        raise MeshLoadError(path, "a directory, not a mesh file" if path.is_dir() else "no such file")
    if path.stat().st_size == 0:  # said as such, not as whatever a format's reader makes of no bytes
        raise MeshLoadError(path, "empty file (0 bytes): mesh has no faces", kind="empty")
    skipped, first_skip = 0, ""
    uv_coords = faces_uv = None
    if suffix == ".obj":
        obj = read_obj(path, uvs=uvs)
        vertices, faces = obj.vertices, obj.faces
        skipped, first_skip = obj.skipped_faces, obj.first_skip
        face_island = island_ids_from_groups(obj) if islands != "uv" else None
        source = "ids" if face_island is not None else None
        if face_island is None and islands != "ids" and obj.any_vt:
            face_island, source = uv_islands(faces, obj.faces_vt), "uv"
        if uvs and obj.any_vt and obj.missing_vt_line is None:
            uv_coords, faces_uv = obj.uvs, obj.faces_vt
    elif suffix in TRIMESH_SUFFIXES:
        vertices, faces, face_island, source, uv_coords, faces_uv = _read_with_trimesh(
            path, y_up=suffix in _Y_UP_SUFFIXES, islands=islands
        )
        if not uvs:
            uv_coords = faces_uv = None
    else:
        raise MeshLoadError(path, f"unsupported file type {suffix!r} (supported: {', '.join(MESH_SUFFIXES)})")
    if len(faces) == 0 and skipped:
        raise MeshLoadError(
            path, f"no usable face: all {skipped} face records are malformed (first: {first_skip})"
        )
    if len(faces) == 0:
        raise MeshLoadError(path, "mesh has no faces", kind="empty")
    if not np.isfinite(vertices).all():
        raise MeshLoadError(path, "vertex coordinates contain NaN or inf", kind="non_finite")
    if uv_coords is not None and not np.isfinite(uv_coords).all():  # asked for: charts and pictures read them
        raise MeshLoadError(path, "texture coordinates contain NaN or inf", kind="non_finite")
    return Mesh(
        vertices=vertices,
        faces=faces,
        face_island=face_island,
        skipped_faces=skipped,
        first_skip=first_skip,
        uvs=uv_coords,
        faces_uv=faces_uv,
        island_source=source,
    )


def _vertex_island_attribute(mesh, suffix: str):
    """The writers' per-vertex island ids from a trimesh mesh, or None."""
    if suffix == ".ply":
        raw = (getattr(mesh, "metadata", None) or {}).get("_ply_raw", {}).get("vertex", {}).get("data")
        names = getattr(getattr(raw, "dtype", None), "names", None) or ()
        return np.asarray(raw[PLY_ISLAND_PROPERTY], np.float64) if PLY_ISLAND_PROPERTY in names else None
    attribute = getattr(mesh, "vertex_attributes", {}).get(ISLAND_ATTRIBUTE)
    return None if attribute is None else np.asarray(attribute, np.float64).reshape(-1)


def _vertex_records(scene, num_vertices: int) -> np.ndarray:
    """(N,) int64 id of what the file records about each vertex of `scene.to_mesh()` besides
    position and UV: its primitive and its normal (glTF NORMAL, PLY nx ny nz), so that
    `islands_from_vertex_uvs` welds coincident vertices only where the file had a reason to write
    them twice. In a primitive without shared vertices (unindexed triangles) every vertex is its own
    record: such a file carries no connectivity, so all its coincident vertices weld."""
    import trimesh

    rows = []
    for part, node in enumerate(scene.graph.nodes_geometry):  # the order to_mesh concatenates in
        geometry = scene.geometry[scene.graph[node][1]]
        if not isinstance(geometry, trimesh.Trimesh):
            continue
        n = len(geometry.vertices)
        cache = geometry._cache  # where trimesh keeps the file's normals (vertex_normals would compute some)
        normals = cache.cache.get("vertex_normals") if "vertex_normals" in cache else None
        if normals is None or len(normals) != n:
            normals = np.zeros((n, 3))
        used = np.bincount(np.asarray(geometry.faces, np.int64).reshape(-1), minlength=n)
        own = np.arange(n) if n and used.max() <= 1 else np.full(n, -1)
        rows.append(np.column_stack([np.full(n, part), own, np.nan_to_num(np.asarray(normals, float))]))
    rows = np.concatenate(rows) if rows else np.zeros((0, 5))
    if len(rows) != num_vertices:  # not to_mesh's layout: no record to trust, weld every twin
        return np.arange(num_vertices, dtype=np.int64)
    return np.unique(rows, axis=0, return_inverse=True)[1].reshape(-1).astype(np.int64)


def _read_with_trimesh(path: pathlib.Path, y_up: bool, islands: str = "auto"):
    import trimesh  # heavy import: only for non-OBJ files

    try:
        scene = trimesh.load(str(path), force="scene", process=False)
        mesh = scene.to_mesh()  # what force="mesh" returns; the scene keeps per-primitive normals
    except Exception as err:  # noqa: BLE001 - trimesh raises many types; all mean "unreadable"
        raise MeshLoadError(path, f"trimesh could not read it: {type(err).__name__}: {err}") from err
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    tris = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    if y_up:  # glTF is Y-up: (x, y, z) → (x, -z, y) puts +Y on +Z
        vertices = np.stack([vertices[:, 0], -vertices[:, 2], vertices[:, 1]], axis=1)
    if len(tris) and (tris.min() < 0 or tris.max() >= len(vertices)):
        raise MeshLoadError(path, "face index out of range", kind="bad_indices")
    uv = getattr(getattr(mesh, "visual", None), "uv", None)
    uv = None if uv is None else np.asarray(uv, np.float64).reshape(-1, 2)
    if uv is not None and (len(uv) != len(vertices) or not np.isfinite(uv).all()):
        uv = None  # texture coordinates that do not match the vertices are not usable
    vertex_island = _vertex_island_attribute(mesh, path.suffix.lower())
    face_island = source = faces_uv = None
    if vertex_island is not None and len(vertex_island) == len(vertices) and islands != "uv":
        face_island = face_islands_from_vertex_ids(tris, vertex_island)
        source = "ids" if face_island is not None else None
    if uv is not None or face_island is not None:
        # Vertices are split at UV seams (and island borders): weld positions for the geometry.
        welded, vertex_id = weld_positions(vertices)
        if face_island is None and uv is not None and islands != "ids":
            records = _vertex_records(scene, len(vertices))
            face_island, source = islands_from_vertex_uvs(tris, vertex_id, uv, records), "uv"
        if uv is not None:
            faces_uv = np.concatenate([tris, np.full((len(tris), 1), -1, np.int64)], axis=1)
        vertices, tris = welded, vertex_id[tris]
    faces = np.concatenate([tris, np.full((len(tris), 1), -1, np.int64)], axis=1)
    return vertices, faces, face_island, source, uv, faces_uv


def mesh_uv_layout(mesh: Mesh) -> tuple[np.ndarray, np.ndarray] | None:
    """(uvs (M, 2), faces_uv (F, 4)) to write for `mesh`: its own UVs when it carries them, else
    its islands parameterized and packed (`sato_jax.mesh.uv.parameterize`), else None (no islands)."""
    if mesh.uvs is not None and mesh.faces_uv is not None and mesh.faces_uv.shape == mesh.faces.shape:
        return np.asarray(mesh.uvs, np.float64), np.asarray(mesh.faces_uv, np.int64)
    if mesh.face_island is None or mesh.num_faces == 0:
        return None
    layout = parameterize(mesh.vertices, mesh.faces, mesh.face_island)
    return layout.uvs, layout.faces_uv


def write_obj(path, mesh: Mesh, header: str = "", uvs: bool = True) -> None:
    """OBJ with ``v`` lines and the faces in their own order, a ``g island_K`` line wherever the
    island changes (the reader's explicit island ids); quads stay quads. With uvs (and islands or UVs to write) also ``vt``
    lines and ``f v/vt`` corners (see `mesh_uv_layout`)."""
    islands = mesh.face_island if mesh.face_island is not None else np.zeros(mesh.num_faces, np.int64)
    layout = mesh_uv_layout(mesh) if uvs else None
    lines = [f"# {line}" for line in header.splitlines()]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.asarray(mesh.vertices, np.float64)]
    if layout is not None:
        lines += [f"vt {u:.6f} {v:.6f}" for u, v in layout[0]]
    current = None
    for f in range(mesh.num_faces):
        if islands[f] != current and mesh.face_island is not None:  # no groups without islands
            current = islands[f]
            lines.append(f"g island_{int(current)}")
        corners = mesh.faces[f]
        keep = corners >= 0
        if layout is None:
            lines.append("f " + " ".join(str(int(c)) for c in corners[keep] + 1))
        else:
            tex = layout[1][f][keep] + 1
            lines.append("f " + " ".join(f"{int(c)}/{int(t)}" for c, t in zip(corners[keep] + 1, tex)))
    pathlib.Path(path).write_text("\n".join(lines) + "\n")


def _split_for_vertex_uvs(mesh: Mesh, layout):
    """Vertices split so every (position, UV index, island) corner triple is one vertex, as GLB and
    PLY need (one UV per vertex) → (positions (K, 3), uv (K, 2) or None, island (K,) float or None,
    triangles (T, 3)). Without UVs and islands the mesh's own vertices and fan triangles."""
    triangles = mesh.triangles()
    if layout is None and mesh.face_island is None:
        return np.asarray(mesh.vertices, np.float64), None, None, triangles
    faces = np.asarray(mesh.faces, np.int64)
    tri_face = triangulate_faces(faces)[1]
    tex = triangulate_faces(layout[1])[0] if layout is not None else np.zeros_like(triangles)
    island = mesh.face_island if mesh.face_island is not None else np.zeros(mesh.num_faces, np.int64)
    key = np.stack([triangles.reshape(-1), tex.reshape(-1), np.repeat(island[tri_face], 3)], axis=1)
    unique, new_index = np.unique(key, axis=0, return_inverse=True)
    positions = np.asarray(mesh.vertices, np.float64)[unique[:, 0]]
    uv = None if layout is None else np.asarray(layout[0], np.float64)[unique[:, 1]]
    vertex_island = None if mesh.face_island is None else unique[:, 2].astype(np.float32)
    return positions, uv, vertex_island, new_index.reshape(-1, 3)


def to_gltf_axes(vertices: np.ndarray) -> np.ndarray:
    """(N, 3) internal Z-up positions → glTF's Y-up: (x, y, z) → (x, z, −y) (the reader inverts it)."""
    vertices = np.asarray(vertices)
    return np.stack([vertices[:, 0], vertices[:, 2], -vertices[:, 1]], axis=1)


def output_path_problem(path, *, directory: bool = False, suffix: str | None = None) -> str | None:
    """Why ``path`` cannot be written as an output file (``directory=True``: made as an output
    directory), said before any work is done: another suffix than the format's (``suffix``, e.g.
    ".png": the writer would put that format under any name), the path an existing directory (a
    file output) or an existing file (a directory output), or its nearest existing ancestor not a
    directory or not writable. None when it can be (missing parent directories are made by the
    writers)."""
    path = pathlib.Path(path)
    if suffix is not None and path.suffix.lower() != suffix:
        return f"this output is written as {suffix[1:].upper()}: give a {suffix} path"
    if directory and path.exists() and not path.is_dir():
        return f"{path} exists and is not a directory"
    if not directory and path.is_dir():
        return f"{path} is a directory"
    for parent in path.parents:  # nearest first
        if parent.exists():
            if not parent.is_dir():
                return f"{parent} is not a directory"
            if not os.access(parent, os.W_OK | os.X_OK):
                return f"cannot write in {parent} (permission denied)"
            return None
    return None


def write_mesh(path, mesh: Mesh, header: str = "", uvs: bool = True) -> pathlib.Path:
    """Write by suffix: .obj (see :func:`write_obj`), .glb (triangulated, Y-up as glTF requires; the
    reader's Z-up conversion inverts it), .ply (triangulated). With islands, GLB gets TEXCOORD_0 and
    a per-vertex ``_ISLAND`` attribute, PLY per-vertex ``s, t`` and ``island`` (vertices split at
    seams); uvs=False leaves the texture coordinates out. Returns the path."""
    path = pathlib.Path(path)
    suffix = path.suffix.lower()
    if suffix not in OUTPUT_SUFFIXES:
        raise ValueError(
            f"{path}: unsupported output type {suffix!r} (supported: {', '.join(OUTPUT_SUFFIXES)})"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".obj":
        write_obj(path, mesh, header, uvs=uvs)
        return path
    import trimesh

    vertices, uv, vertex_island, triangles = _split_for_vertex_uvs(
        mesh, mesh_uv_layout(mesh) if uvs else None
    )
    if suffix == ".glb":
        vertices = to_gltf_axes(vertices)
    visual = None if uv is None else trimesh.visual.TextureVisuals(uv=uv)
    tm = trimesh.Trimesh(vertices=vertices, faces=triangles, process=False, visual=visual)
    if vertex_island is not None:
        tm.vertex_attributes[ISLAND_ATTRIBUTE if suffix == ".glb" else PLY_ISLAND_PROPERTY] = vertex_island
    tm.export(str(path))
    return path
