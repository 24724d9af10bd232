"""The in-memory mesh type shared by I/O, tokenizer, data pipeline and evaluation."""

from __future__ import annotations

import dataclasses

import numpy as np

from sato_jax.mesh.triangulate import triangulate_faces


class MeshLoadError(ValueError):
    """A mesh file could not be read: the message names the file and the reason. ``kind`` sorts it
    for the counts of ``sato_jax.data.preprocess``: "empty" (no faces), "non_finite" (NaN / inf
    coordinates), "bad_indices" (a face refers to a vertex that does not exist), else "unreadable"."""

    def __init__(self, path, reason: str, kind: str = "unreadable"):
        self.path = str(path)
        self.reason = reason
        self.kind = kind
        super().__init__(f"{self.path}: {reason}")


def skipped_faces_note(path, skipped_faces: int, first_skip: str) -> str | None:
    """The one line every reader of mesh files says when the OBJ reader skipped malformed face
    records (`Mesh.skipped_faces` / `Mesh.first_skip`): "PATH: skipped N malformed face record(s)
    (first: line L: reason)"; None when none was skipped. Callers add their prefix ("warning: ")."""
    if not skipped_faces:
        return None
    return f"{path}: skipped {skipped_faces} malformed face record(s) (first: {first_skip})"


@dataclasses.dataclass
class Mesh:
    """A polygon mesh with up to 4 corners per face.

    vertices:    (N, 3) float64 positions (z up).
    faces:       (F, 4) int64 vertex indices; triangles have -1 in the last column.
    face_island: (F,) int64 UV-island id per face, or None when the source has no UVs.
    skipped_faces: malformed face records the reader skipped (OBJ); first_skip: "line N: reason"
                 of the first of them, "" when none was skipped.
    uvs:         (M, 2) float64 texture coordinates, or None (filled by `load_mesh(..., uvs=True)`).
    faces_uv:    (F, 4) int64 index into `uvs` per face corner, -1 padded, or None.
    island_source: where face_island came from: "ids" (explicit island ids written with the
                 file: OBJ `g island_K` groups, a GLB/PLY per-vertex island attribute), "uv" (UV
                 connectivity), or None (not read from a file / no islands).
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_island: np.ndarray | None = None
    skipped_faces: int = 0
    first_skip: str = ""
    uvs: np.ndarray | None = None
    faces_uv: np.ndarray | None = None
    island_source: str | None = None

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    def is_quad(self) -> np.ndarray:
        """(F,) bool: which faces are quads."""
        return self.faces[:, 3] >= 0

    def triangles(self) -> np.ndarray:
        """(T, 3) int64: every quad split as (v0, v1, v2), (v0, v2, v3) — a fan from v0."""
        return triangulate_faces(self.faces)[0]
