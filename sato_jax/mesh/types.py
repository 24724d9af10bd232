"""The in-memory mesh type shared by I/O, tokenizer, data pipeline and evaluation."""

from __future__ import annotations

import dataclasses

import numpy as np

from sato_jax.mesh.triangulate import triangulate_faces


class MeshLoadError(ValueError):
    """A mesh file could not be read: the message names the file and the reason."""

    def __init__(self, path, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


@dataclasses.dataclass
class Mesh:
    """A polygon mesh with up to 4 corners per face.

    vertices:    (N, 3) float64 positions (z up).
    faces:       (F, 4) int64 vertex indices; triangles have -1 in the last column.
    face_island: (F,) int64 UV-island id per face, or None when the source has no UVs.
    skipped_faces: malformed face records the reader skipped (OBJ); first_skip: "line N: reason"
                 of the first of them, "" when none was skipped.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_island: np.ndarray | None = None
    skipped_faces: int = 0
    first_skip: str = ""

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
