"""The in-memory mesh type shared by I/O, tokenizer, data pipeline and evaluation."""

from __future__ import annotations

import dataclasses

import numpy as np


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
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_island: np.ndarray | None = None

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


def triangulate_faces(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fan-triangulate (F, 4) faces (-1 padded) → ((T, 3) triangles, (T,) source face index)."""
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] not in (3, 4):
        raise ValueError(f"faces must be (F, 3) or (F, 4), got shape {faces.shape}")
    first = faces[:, :3]
    if faces.shape[1] == 3:
        return first, np.arange(len(faces))
    quads = np.flatnonzero(faces[:, 3] >= 0)
    second = faces[quads][:, [0, 2, 3]]
    tris = np.concatenate([first, second])
    src = np.concatenate([np.arange(len(faces)), quads])
    order = np.argsort(src, kind="stable")
    return tris[order], src[order]
