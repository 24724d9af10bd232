"""Mesh files by suffix: `load_mesh` (OBJ through `sato_jax.mesh.obj`, trimesh for the rest) and
`write_mesh` (OBJ with quads and island groups, GLB, PLY).

OBJ keeps triangles and quads as they are (larger polygons are fan-triangulated from their first
corner) and derives UV islands from the per-corner ``vt`` indices; GLB/GLTF/PLY/STL/OFF go through
trimesh (triangles only, no islands), with glTF's Y-up converted to Z-up (and back on writing).
Any reading failure raises `MeshLoadError` naming the file and the reason.
"""

from __future__ import annotations

import pathlib

import numpy as np

from sato_jax.mesh.obj import read_obj
from sato_jax.mesh.topology import uv_islands
from sato_jax.mesh.types import Mesh, MeshLoadError

TRIMESH_SUFFIXES = (".glb", ".gltf", ".ply", ".stl", ".off")
MESH_SUFFIXES = (".obj",) + TRIMESH_SUFFIXES  # what load_mesh reads
OUTPUT_SUFFIXES = (".obj", ".glb", ".ply")  # what write_mesh writes
_Y_UP_SUFFIXES = (".glb", ".gltf")


def load_mesh(path) -> Mesh:
    """Read a mesh file → `Mesh` (vertices (N, 3) float64, faces (F, 4) int64 -1 padded,
    face_island (F,) int64 or None; skipped_faces / first_skip: OBJ face records skipped as
    malformed). Raises MeshLoadError (file + reason) for a missing/unreadable file, an unknown
    suffix, a malformed vertex (with its line), NaN/inf coordinates or a mesh with no usable face."""
    path = pathlib.Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise MeshLoadError(path, "no such file")
    skipped, first_skip = 0, ""
    if suffix == ".obj":
        obj = read_obj(path)
        vertices, faces = obj.vertices, obj.faces
        face_island = uv_islands(faces, obj.faces_vt) if obj.any_vt else None
        skipped, first_skip = obj.skipped_faces, obj.first_skip
    elif suffix in TRIMESH_SUFFIXES:
        vertices, faces, face_island = _read_with_trimesh(path, y_up=suffix in _Y_UP_SUFFIXES)
    else:
        raise MeshLoadError(path, f"unsupported file type {suffix!r} (supported: {', '.join(MESH_SUFFIXES)})")
    if len(faces) == 0 and skipped:
        raise MeshLoadError(
            path, f"no usable face: all {skipped} face records are malformed (first: {first_skip})"
        )
    if len(faces) == 0:
        raise MeshLoadError(path, "mesh has no faces")
    if not np.isfinite(vertices).all():
        raise MeshLoadError(path, "vertex coordinates contain NaN or inf")
    return Mesh(
        vertices=vertices, faces=faces, face_island=face_island, skipped_faces=skipped, first_skip=first_skip
    )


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


def write_obj(path, mesh: Mesh, header: str = "") -> None:
    """OBJ with ``v`` lines and faces grouped by island (``g island_K``, K ascending); quads stay quads."""
    islands = mesh.face_island if mesh.face_island is not None else np.zeros(mesh.num_faces, np.int64)
    lines = [f"# {line}" for line in header.splitlines()]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.asarray(mesh.vertices, np.float64)]
    order = np.argsort(islands, kind="stable")
    current = None
    for f in order:
        if islands[f] != current:
            current = islands[f]
            lines.append(f"g island_{int(current)}")
        corners = mesh.faces[f]
        corners = corners[corners >= 0] + 1
        lines.append("f " + " ".join(str(int(c)) for c in corners))
    pathlib.Path(path).write_text("\n".join(lines) + "\n")


def write_mesh(path, mesh: Mesh, header: str = "") -> pathlib.Path:
    """Write by suffix: .obj (see :func:`write_obj`), .glb (triangulated, Y-up as glTF requires; the
    reader's Z-up conversion inverts it), .ply (triangulated). Returns the path."""
    path = pathlib.Path(path)
    suffix = path.suffix.lower()
    if suffix not in OUTPUT_SUFFIXES:
        raise ValueError(
            f"{path}: unsupported output type {suffix!r} (supported: {', '.join(OUTPUT_SUFFIXES)})"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".obj":
        write_obj(path, mesh, header)
        return path
    import trimesh

    vertices = np.asarray(mesh.vertices, np.float64)
    if suffix == ".glb":  # internal Z-up → glTF Y-up: (x, y, z) → (x, z, −y)
        vertices = np.stack([vertices[:, 0], vertices[:, 2], -vertices[:, 1]], axis=1)
    tm = trimesh.Trimesh(vertices=vertices, faces=mesh.triangles(), process=False)
    tm.export(str(path))
    return path
