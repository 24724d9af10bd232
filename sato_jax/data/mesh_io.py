"""Mesh file loading: a polygon- and UV-preserving OBJ reader, trimesh for everything else.

`load_mesh(path) -> Mesh` is the one entry point. OBJ keeps triangles and quads as they are (larger
polygons are fan-triangulated from their first corner) and derives UV islands from the per-corner
``vt`` indices; GLB/GLTF/PLY/STL/OFF go through trimesh (triangles only, no islands), with glTF's
Y-up converted to Z-up. Any failure raises `MeshLoadError` naming the file and the reason.
"""

from __future__ import annotations

import pathlib

import numpy as np

from sato_jax.data.mesh import Mesh, MeshLoadError

TRIMESH_SUFFIXES = (".glb", ".gltf", ".ply", ".stl", ".off")
MESH_SUFFIXES = (".obj",) + TRIMESH_SUFFIXES
_Y_UP_SUFFIXES = (".glb", ".gltf")


def load_mesh(path) -> Mesh:
    """Read a mesh file → `Mesh` (vertices (N, 3) float64, faces (F, 4) int64 -1 padded,
    face_island (F,) int64 or None). Raises MeshLoadError (file + reason) for a missing/unreadable
    file, an unknown suffix, malformed face lines, out-of-range indices, NaN/inf coordinates or a
    mesh with no face."""
    path = pathlib.Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise MeshLoadError(path, "no such file")
    if suffix == ".obj":
        vertices, faces, face_island = _read_obj(path)
    elif suffix in TRIMESH_SUFFIXES:
        vertices, faces, face_island = _read_with_trimesh(path, y_up=suffix in _Y_UP_SUFFIXES)
    else:
        raise MeshLoadError(path, f"unsupported file type {suffix!r} (supported: {', '.join(MESH_SUFFIXES)})")
    if len(faces) == 0:
        raise MeshLoadError(path, "mesh has no faces")
    if not np.isfinite(vertices).all():
        raise MeshLoadError(path, "vertex coordinates contain NaN or inf")
    return Mesh(vertices=vertices, faces=faces, face_island=face_island)


def _read_with_trimesh(path: pathlib.Path, y_up: bool):
    import trimesh  # heavy import: only for non-OBJ files

    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as err:  # noqa: BLE001 - trimesh raises many types; all mean "unreadable"
        raise MeshLoadError(path, f"trimesh could not read it: {type(err).__name__}: {err}") from err
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    tris = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    if y_up:  # glTF is Y-up: (x, y, z) → (x, -z, y) puts +Y on +Z
        vertices = np.stack([vertices[:, 0], -vertices[:, 2], vertices[:, 1]], axis=1)
    if len(tris) and (tris.min() < 0 or tris.max() >= len(vertices)):
        raise MeshLoadError(path, "face index out of range")
    faces = np.concatenate([tris, np.full((len(tris), 1), -1, np.int64)], axis=1)
    return vertices, faces, None


def _resolve(index: int, count: int, what: str, path, lineno: int) -> int:
    """OBJ 1-based / negative-relative index → 0-based (range checked later for positives)."""
    if index > 0:
        return index - 1
    if index < 0 and count + index >= 0:
        return count + index
    raise MeshLoadError(path, f"line {lineno}: {what} index {index} is invalid ({count} defined so far)")


def _read_obj(path: pathlib.Path):
    """Parse an OBJ file → (vertices (N,3) float64, faces (F,4) int64, face_island or None)."""
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except OSError as err:
        raise MeshLoadError(path, f"cannot read file: {err}") from err
    coords: list[str] = []
    n_v = n_vt = 0
    corner_v: list[int] = []
    corner_vt: list[int] = []
    face_size: list[int] = []
    any_vt = False
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line or line[0] not in "vf":
            continue
        parts = line.split()
        if not parts:
            continue
        tag = parts[0]
        if tag == "v":
            if len(parts) < 4:
                raise MeshLoadError(path, f"line {lineno}: vertex needs 3 coordinates")
            coords.extend(parts[1:4])
            n_v += 1
        elif tag == "vt":
            n_vt += 1
        elif tag == "f":
            if len(parts) < 4:
                raise MeshLoadError(
                    path, f"line {lineno}: face needs at least 3 corners, got {len(parts) - 1}"
                )
            for corner in parts[1:]:
                fields = corner.split("/")
                try:
                    vi = int(fields[0])
                    vti = int(fields[1]) if len(fields) > 1 and fields[1] else None
                except ValueError as err:
                    raise MeshLoadError(path, f"line {lineno}: bad face corner {corner!r}") from err
                corner_v.append(_resolve(vi, n_v, "vertex", path, lineno))
                if vti is None:
                    corner_vt.append(-1)
                else:
                    corner_vt.append(_resolve(vti, n_vt, "texture coordinate", path, lineno))
                    any_vt = True
            face_size.append(len(parts) - 1)
    try:
        vertices = np.array(coords, dtype=np.float64).reshape(-1, 3)
    except ValueError as err:
        raise MeshLoadError(path, f"bad vertex coordinate: {err}") from err
    cv = np.asarray(corner_v, np.int64)
    cvt = np.asarray(corner_vt, np.int64)
    if len(cv) and cv.max() >= n_v:
        raise MeshLoadError(path, f"face references vertex {int(cv.max()) + 1} but only {n_v} are defined")
    if len(cvt) and cvt.max() >= n_vt:
        raise MeshLoadError(
            path, f"face references texture coordinate {int(cvt.max()) + 1} but only {n_vt} exist"
        )
    faces, faces_vt = _polygons_to_faces(cv, cvt, np.asarray(face_size, np.int64))
    face_island = _uv_islands(faces, faces_vt) if any_vt else None
    return vertices, faces, face_island


def _polygons_to_faces(corner_v, corner_vt, size):
    """Flat polygon corners → (F, 4) faces and (F, 4) vt indices (-1 padded); polygons with > 4
    corners become fans (p0, p_k, p_k+1) in place, keeping input order."""
    start = np.cumsum(size) - size
    small = size <= 4
    # Rows for triangles/quads: gather up to 4 corners, pad the 4th for triangles.
    s_start, s_size = start[small], size[small]
    cols = np.arange(4)[None, :]
    gather = s_start[:, None] + np.minimum(cols, s_size[:, None] - 1)
    pad = cols >= s_size[:, None]
    small_v = np.where(pad, -1, corner_v[gather]) if len(s_start) else np.zeros((0, 4), np.int64)
    small_vt = np.where(pad, -1, corner_vt[gather]) if len(s_start) else np.zeros((0, 4), np.int64)
    # Fans for larger polygons.
    big = np.flatnonzero(~small)
    n_tri = size[big] - 2
    fan_src = np.repeat(big, n_tri)
    k = np.arange(n_tri.sum()) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri) + 1
    base = start[fan_src]
    idx = np.stack([base, base + k, base + k + 1, base], axis=1)
    fan_v = corner_v[idx] if len(idx) else np.zeros((0, 4), np.int64)
    fan_vt = corner_vt[idx] if len(idx) else np.zeros((0, 4), np.int64)
    if len(idx):
        fan_v[:, 3] = -1
        fan_vt[:, 3] = -1
    src = np.concatenate([np.flatnonzero(small), fan_src])
    order = np.argsort(src, kind="stable")
    faces = np.concatenate([small_v, fan_v])[order]
    faces_vt = np.concatenate([small_vt, fan_vt])[order]
    return faces.astype(np.int64), faces_vt.astype(np.int64)


def uv_islands(faces, faces_vt) -> np.ndarray:
    """(F,) int64 island id: faces connected through edges whose two corners share both the
    position index and the texture-coordinate index. faces, faces_vt: (F, 4) int, -1 padded."""
    return _uv_islands(np.asarray(faces, np.int64), np.asarray(faces_vt, np.int64))


def _uv_islands(faces: np.ndarray, faces_vt: np.ndarray) -> np.ndarray | None:
    import scipy.sparse  # lazy: keeps `import sato_jax.data` light
    from scipy.sparse.csgraph import connected_components

    n_faces = len(faces)
    if n_faces == 0:
        return np.zeros(0, np.int64)
    quad = faces[:, 3] >= 0
    n_corner = np.where(quad, 4, 3)[:, None]
    slot = np.arange(4)[None, :]
    nxt = (slot + 1) % n_corner
    valid = (slot < n_corner).reshape(-1)
    # Dense id per (position, vt) corner pair; an edge is the unordered pair of corner ids.
    pair = np.stack([faces.reshape(-1), faces_vt.reshape(-1)], axis=1)
    _, corner_id = np.unique(pair, axis=0, return_inverse=True)
    corner_id = corner_id.reshape(n_faces, 4)
    a = corner_id.reshape(-1)[valid]
    b = np.take_along_axis(corner_id, nxt, axis=1).reshape(-1)[valid]
    face_of = np.repeat(np.arange(n_faces), 4)[valid]
    stride = int(corner_id.max()) + 1
    key = np.minimum(a, b) * stride + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    same = key[order][1:] == key[order][:-1]
    src, dst = face_of[order][:-1][same], face_of[order][1:][same]
    graph = scipy.sparse.coo_matrix((np.ones(len(src)), (src, dst)), shape=(n_faces, n_faces))
    return connected_components(graph, directed=False)[1].astype(np.int64)
