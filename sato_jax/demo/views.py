"""GLB files for the page's 3-D viewers (Gradio's Model3D draws glTF with vertex colours).

The downloads are written by ``sato_jax.mesh.write_mesh``; these files are for looking only:
every triangle gets its own three vertices, so faces are flat-shaded and each takes its island's
colour (the palette of ``sato_jax.eval.pictures``, as in the UV layout picture beside them).
"""

from __future__ import annotations

import pathlib

import numpy as np

from sato_jax.eval.pictures import island_colors
from sato_jax.mesh import Mesh, triangulate_faces
from sato_jax.mesh.io import to_gltf_axes

POINT_SIZE = 0.006  # edge of the tetrahedron drawn per point, in the unit token frame
POINT_COLOR = (0.30, 0.45, 0.80)
# A regular tetrahedron around the origin (corners of alternate cube vertices) and its faces.
_TETRA = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], np.float64) / np.sqrt(8)
_TETRA_FACES = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]], np.int64)


def _export(path, positions: np.ndarray, rgb: np.ndarray) -> pathlib.Path:
    """Triangles given as (3T, 3) Z-up corner positions with (3T, 3) float RGB → a GLB at path."""
    import trimesh

    path = pathlib.Path(path)
    rgba = np.concatenate([np.clip(rgb, 0, 1) * 255, np.full((len(rgb), 1), 255)], axis=1)
    tm = trimesh.Trimesh(
        vertices=to_gltf_axes(positions),
        faces=np.arange(len(positions), dtype=np.int64).reshape(-1, 3),
        vertex_colors=rgba.astype(np.uint8),
        process=False,
    )
    tm.export(str(path))
    return path


def island_view(mesh: Mesh, path) -> pathlib.Path:
    """GLB of ``mesh`` (quads fan-split) with each face in its island's colour (grey without islands)."""
    triangles, source = triangulate_faces(np.asarray(mesh.faces, np.int64))
    colors = island_colors(mesh.face_island, mesh.num_faces)[source]
    positions = np.asarray(mesh.vertices, np.float64)[triangles].reshape(-1, 3)
    return _export(path, positions, np.repeat(colors, 3, axis=0))


def cloud_view(points: np.ndarray, path) -> pathlib.Path:
    """GLB of a point cloud (P, >=3): one small tetrahedron per point."""
    xyz = np.asarray(points, np.float64)[:, :3]
    corners = xyz[:, None, :] + POINT_SIZE * _TETRA[None]  # (P, 4, 3)
    positions = corners[:, _TETRA_FACES].reshape(-1, 3)
    return _export(path, positions, np.tile(POINT_COLOR, (len(positions), 1)))
