"""Write a generated mesh: OBJ (quads kept, one ``g island_K`` group per UV island), GLB or PLY."""

from __future__ import annotations

import pathlib

import numpy as np

from sato_jax.data.mesh import Mesh

OUTPUT_SUFFIXES = (".obj", ".glb", ".ply")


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
