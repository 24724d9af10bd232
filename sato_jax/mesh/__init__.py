"""The bottom layer: the `Mesh` type, mesh files (OBJ parser, trimesh formats, writers), fan
triangulation, SPEC §2.1 normalization and face connectivity. NumPy only at import time (scipy and
trimesh are imported where used); every other sato_jax package may import from here.

- `types`:       `Mesh`, `MeshLoadError`, `skipped_faces_note` (the line that says skipped faces).
- `obj`:         the one OBJ parser (`read_obj`: positions, quads, per-corner vt, g/o groups) and
                 the readers built on it (`read_obj_uv`, `obj_group_islands`).
- `io`:          `load_mesh` / `write_mesh` by suffix (`MESH_SUFFIXES`, `OUTPUT_SUFFIXES`).
- `triangulate`: `triangulate_faces` (fan from the first corner).
- `normalize`:   `normalize_vertices` (bounding-box centre at the origin, longest side 1).
- `topology`:    `face_components` (edge or vertex connectivity), `uv_islands`, half-edge helpers.
- `geometry`:    `sample_surface` (area-weighted points with normals), `has_area`, `chamfer_distance`.
"""

from sato_jax.mesh.geometry import chamfer_distance, has_area, sample_surface
from sato_jax.mesh.io import MESH_SUFFIXES, OUTPUT_SUFFIXES, load_mesh, output_path_problem, write_mesh
from sato_jax.mesh.normalize import normalize_vertices
from sato_jax.mesh.topology import face_components, uv_islands
from sato_jax.mesh.triangulate import triangulate_faces
from sato_jax.mesh.types import Mesh, MeshLoadError, skipped_faces_note

__all__ = [
    "MESH_SUFFIXES",
    "OUTPUT_SUFFIXES",
    "Mesh",
    "MeshLoadError",
    "chamfer_distance",
    "face_components",
    "has_area",
    "load_mesh",
    "normalize_vertices",
    "output_path_problem",
    "sample_surface",
    "skipped_faces_note",
    "triangulate_faces",
    "uv_islands",
    "write_mesh",
]
