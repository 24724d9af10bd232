"""Mesh clean-up before the metrics (`evaluate --clean`), with PyMeshLab.

The paper says only that it follows MeshMosaic's clean-up. These are the PyMeshLab filters that
match that description, applied in this order (the face island ids ride along as PyMeshLab's
per-face scalar, so UV metrics still see the islands):

1. ``meshing_remove_duplicate_vertices``  — merge vertices at identical positions
2. ``meshing_remove_duplicate_faces``     — drop faces that repeat another face's vertices
3. ``meshing_remove_null_faces``          — drop zero-area faces
4. ``meshing_repair_non_manifold_edges``  — remove faces until no edge has more than 2 faces
5. ``meshing_remove_unreferenced_vertices`` — drop vertices no face uses

PyMeshLab works on triangles, so the cleaned mesh is triangulated (fan from each quad's first
corner). `clean_mesh` reports what each step removed.

Import order: pymeshlab 2025.7 bundles an Embree older than the one Blender's bpy 5.0 links, so
``import bpy`` fails with "undefined symbol: rtcGetSceneTraversable" once pymeshlab is loaded;
bpy first, then pymeshlab, works. `evaluate --clean` with the bpy/auto backend imports bpy first.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sato_jax.mesh import Mesh, triangulate_faces

FILTERS = (
    "meshing_remove_duplicate_vertices",
    "meshing_remove_duplicate_faces",
    "meshing_remove_null_faces",
    "meshing_repair_non_manifold_edges",
    "meshing_remove_unreferenced_vertices",
)


def clean_mesh(mesh: Mesh) -> tuple[Mesh, dict]:
    """Run `FILTERS` on `mesh` → (cleaned triangle mesh with its face islands carried over,
    {"vertices": [before, after], "faces": [triangles before, after], filter name: faces removed}).
    Raises ValueError when nothing is left."""
    import pymeshlab

    triangles, source = triangulate_faces(mesh.faces)
    island = mesh.face_island
    scalar = np.zeros(len(triangles)) if island is None else np.asarray(island, np.float64)[source]
    meshes = pymeshlab.MeshSet()
    meshes.add_mesh(
        pymeshlab.Mesh(
            vertex_matrix=np.asarray(mesh.vertices, np.float64),
            face_matrix=np.asarray(triangles, np.int32),
            f_scalar_array=scalar,
        )
    )
    report = {"vertices": [mesh.num_vertices, 0], "faces": [len(triangles), 0]}
    for name in FILTERS:
        before = meshes.current_mesh().face_number()
        getattr(meshes, name)()
        report[name] = int(before - meshes.current_mesh().face_number())
    out = meshes.current_mesh()
    vertices = np.asarray(out.vertex_matrix(), np.float64)
    faces = np.asarray(out.face_matrix(), np.int64).reshape(-1, 3)
    if len(faces) == 0:
        raise ValueError("clean-up removed every face")
    report["vertices"][1], report["faces"][1] = len(vertices), len(faces)
    if island is not None:
        island = np.rint(np.asarray(out.face_scalar_array(), np.float64)).astype(np.int64)
    padded = np.concatenate([faces, np.full((len(faces), 1), -1, np.int64)], axis=1)
    return dataclasses.replace(
        mesh, vertices=vertices, faces=padded, face_island=island, uvs=None, faces_uv=None
    ), report
